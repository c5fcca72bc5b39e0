"""Bridge firmware (MicroPython, the micro:bit plugged into the host by USB).

USB serial (UART) bytes in -> ``protocol.Decoder`` -> valid frames re-broadcast over the
micro:bit radio, up to 4 frames per packet. Garbage on the serial line never reaches the radio.
The bridge does not filter robot ids: every car hears every frame and keeps its own.

Copy ``protocol.py`` beside this file on the micro:bit (see firmware/__init__.py).
"""

try:
    from mrt_deploy import protocol  # host: tests import the logic from the package
except ImportError:
    import protocol  # micro:bit: protocol.py copied beside this file

BAUDRATE = 115200
FRAMES_PER_PACKET = protocol.RADIO_PACKET_LEN // protocol.FRAME_LEN


class Bridge:
    """Serial -> radio forwarding; call ``step()`` in the main loop.

    ``uart`` needs ``any()`` and ``read()`` (``microbit.uart``); ``radio`` needs
    ``send_bytes(data)``.
    """

    def __init__(self, uart, radio):
        self.uart = uart
        self.radio = radio
        self.decoder = protocol.Decoder()
        self.packets_sent = 0

    def step(self):
        if not self.uart.any():
            return 0
        data = self.uart.read()
        if not data:
            return 0
        frames = self.decoder.feed(data)
        for i in range(0, len(frames), FRAMES_PER_PACKET):
            packet = b"".join(
                protocol.encode(f.robot_id, f.left_mm_s, f.right_mm_s, f.seq)
                for f in frames[i:i + FRAMES_PER_PACKET]
            )
            self.radio.send_bytes(packet)
            self.packets_sent += 1
        return len(frames)


def main():
    from microbit import display, uart
    import micropython
    import radio

    # Frames are binary and contain 0x03 (Ctrl-C) bytes, which would raise KeyboardInterrupt
    # on the USB REPL stream; switch that off while the bridge runs.
    try:
        micropython.kbd_intr(-1)
    except AttributeError:
        pass
    display.show("B")
    radio.config(group=protocol.RADIO_GROUP, length=protocol.RADIO_PACKET_LEN)
    radio.on()
    uart.init(baudrate=BAUDRATE)
    bridge = Bridge(uart, radio)
    while True:
        bridge.step()
