"""Bridge firmware (MicroPython, the micro:bit plugged into the host by USB).

USB serial (UART) bytes in -> ``protocol.Decoder`` -> valid wheels frames re-broadcast over the
micro:bit radio, up to 5 frames per packet. Garbage on the serial line never reaches the radio:
only frames whose CRC-16 holds, of this protocol version, are re-encoded and sent (a test
feeds the bridge random bytes). The bridge does not filter robot ids: every car hears every
frame and keeps its own.

The bridge reports back on the serial line (``protocol.encode_status``): after every batch of
frames it received (the acknowledgement: ``ack_seq`` is the last frame's sequence) and every
``STATUS_PERIOD_MS`` without one (the heartbeat), with the time since it last put a frame on
the radio. Frames of another protocol version are not forwarded; the status says so, and the
LEDs show the version (a stream of the unversioned version-1 frames as version 1). A host that
sees that silence pass the cars' 300 ms watchdog knows every car has
stopped; a host that gets no status knows the link is dead (or the bridge runs old firmware).

Copy ``protocol.py`` beside this file on the micro:bit (see firmware/__init__.py).
"""

try:
    from mrt_deploy import protocol  # host: tests import the logic from the package
except ImportError:
    import protocol  # micro:bit: protocol.py copied beside this file

BAUDRATE = 115200
FRAMES_PER_PACKET = protocol.RADIO_PACKET_LEN // protocol.FRAME_LEN
STATUS_PERIOD_MS = 100


class Bridge:
    """Serial -> radio forwarding and status reports; call ``step()`` in the main loop.

    ``uart`` needs ``any()``, ``read()`` and ``write(data)`` (``microbit.uart``); ``radio``
    needs ``send_bytes(data)``; ``clock`` needs ``ticks_ms()`` and ``ticks_diff(new, old)``
    (``utime``). Without a clock the bridge acknowledges received frames but sends no
    heartbeat and reports ``silent`` as 0.
    """

    def __init__(self, uart, radio, clock=None):
        self.uart = uart
        self.radio = radio
        self.clock = clock
        self.decoder = protocol.Decoder()
        self.packets_sent = 0
        self.statuses_sent = 0
        self.ack_seq = 0
        self._status_seq = 0
        now = clock.ticks_ms() if clock is not None else 0
        self._last_radio_ms = now
        self._last_status_ms = now
        self._radio_ever = False
        self.legacy_host = False  # version-1 frames seen on the serial line (main() shows it)

    def _silent_ms(self, now):
        if self.clock is None:
            return 0
        if not self._radio_ever:
            return 2550
        return self.clock.ticks_diff(now, self._last_radio_ms)

    def send_status(self, now=0):
        d = self.decoder
        flags = protocol.STATUS_FOREIGN_VERSION if d.foreign_versions else 0
        self.uart.write(protocol.encode_status(self._status_seq, self.ack_seq, d.frames,
                                               d.bad_bytes, self._silent_ms(now), flags))
        self._status_seq = (self._status_seq + 1) & 0xFF
        self._last_status_ms = now
        self.statuses_sent += 1

    def step(self):
        now = self.clock.ticks_ms() if self.clock is not None else 0
        frames = []
        got = False
        if self.uart.any():
            data = self.uart.read()
            if data:
                got = True
                frames = self.decoder.feed(data)
                if not frames and self.legacy_host is False and protocol.looks_like_legacy(data):
                    self.legacy_host = True  # an old host: unversioned version-1 frames
        for i in range(0, len(frames), FRAMES_PER_PACKET):
            packet = b"".join(f.encode() for f in frames[i:i + FRAMES_PER_PACKET])
            self.radio.send_bytes(packet)
            self.packets_sent += 1
        if frames:
            self.ack_seq = frames[-1].seq
            self._last_radio_ms = now
            self._radio_ever = True
        if frames or (got and self.decoder.foreign_versions):
            self.send_status(now)
        elif self.clock is not None and self.clock.ticks_diff(
                now, self._last_status_ms) >= STATUS_PERIOD_MS:
            self.send_status(now)
        return len(frames)


def main():
    from microbit import display, uart
    import micropython
    import radio
    import utime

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
    bridge = Bridge(uart, radio, utime)
    shown = False
    while True:
        bridge.step()
        if (bridge.decoder.foreign_versions or bridge.legacy_host) and not shown:
            # The host speaks another protocol version: say so on the LEDs (and in the status).
            version = 1 if bridge.legacy_host else bridge.decoder.last_foreign_version
            display.scroll("HOST V" + str(version) + "?", wait=False)
            shown = True
