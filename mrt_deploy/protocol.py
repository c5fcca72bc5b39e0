"""Wheel-speed command frames shared by the host, the bridge micro:bit and the cars.

This one file runs unchanged on CPython (host) and on MicroPython (micro:bit): it uses no
numpy, no ``struct``, no dataclasses, no type annotations and no f-strings. On the micro:bit
copy it beside ``bridge.py`` / ``car.py`` (``ufs put protocol.py`` with ``microfs``).

Frame layout (8 bytes, integers little-endian, speeds two's complement)::

    | offset | size | field        | range / meaning                                       |
    |--------|------|--------------|-------------------------------------------------------|
    | 0      | 1    | start byte   | 0xA5                                                  |
    | 1      | 1    | robot id     | 0..254 one car; 255 = broadcast (every car obeys)     |
    | 2      | 2    | left speed   | int16, left wheel speed [mm/s], -32768..32767         |
    | 4      | 2    | right speed  | int16, right wheel speed [mm/s], -32768..32767        |
    | 6      | 1    | sequence     | 0..255, +1 per frame sent by the host, wraps          |
    | 7      | 1    | checksum     | CRC-8 (poly 0x07, init 0x00) over bytes 1..6          |

A broadcast frame with zero speeds (``encode_stop_all``) stops every car at once. Positive
speeds drive the wheel forward; the host converts (v, w) with v = (v_l + v_r) / 2 and
w = (v_l - v_r) / L (thesis eq. 3.1-3.2).

``Decoder`` takes any byte stream (serial line or radio packets), resynchronises on the start
byte, returns only frames whose checksum holds and counts what it had to throw away. It never
raises on garbage.
"""

START_BYTE = 0xA5
BROADCAST_ID = 255
# Radio settings shared by bridge.py and car.py (micro:bit ``radio.config``); every car and the
# bridge of one arena must use the same group. A packet carries up to 4 frames.
RADIO_GROUP = 42
RADIO_PACKET_LEN = 32
FRAME_LEN = 8
SPEED_MIN_MM_S = -32768
SPEED_MAX_MM_S = 32767


def crc8(data, start=0, end=None):
    """CRC-8 with polynomial x^8 + x^2 + x + 1 (0x07), initial value 0, no reflection."""
    if end is None:
        end = len(data)
    crc = 0
    for i in range(start, end):
        crc ^= data[i]
        for _ in range(8):
            if crc & 0x80:
                crc = ((crc << 1) ^ 0x07) & 0xFF
            else:
                crc = (crc << 1) & 0xFF
    return crc


def _speed_to_int(value, name):
    # NaN is the only value that differs from itself; inf fails the range check.
    if value != value:
        raise ValueError(name + " is NaN; send a finite wheel speed in mm/s")
    if value < SPEED_MIN_MM_S - 0.5 or value >= SPEED_MAX_MM_S + 0.5:
        raise ValueError(
            name + " = " + str(value) + " mm/s is outside the int16 range "
            + str(SPEED_MIN_MM_S) + ".." + str(SPEED_MAX_MM_S) + "; clamp it before encoding"
        )
    return int(round(value))


class Frame:
    """One decoded command: ``robot_id``, ``left_mm_s``, ``right_mm_s``, ``seq``."""

    def __init__(self, robot_id, left_mm_s, right_mm_s, seq):
        self.robot_id = robot_id
        self.left_mm_s = left_mm_s
        self.right_mm_s = right_mm_s
        self.seq = seq

    def is_broadcast(self):
        return self.robot_id == BROADCAST_ID

    def is_stop(self):
        return self.left_mm_s == 0 and self.right_mm_s == 0

    def __eq__(self, other):
        return (
            isinstance(other, Frame)
            and self.robot_id == other.robot_id
            and self.left_mm_s == other.left_mm_s
            and self.right_mm_s == other.right_mm_s
            and self.seq == other.seq
        )

    def __repr__(self):
        return "Frame(robot_id=%d, left_mm_s=%d, right_mm_s=%d, seq=%d)" % (
            self.robot_id, self.left_mm_s, self.right_mm_s, self.seq)


def encode(robot_id, left_mm_s, right_mm_s, seq):
    """Pack one command into an 8-byte frame (see the module table).

    Speeds are rounded to whole mm/s. Raises ValueError for an id outside 0..255, a speed that
    is NaN, infinite or outside int16, or a sequence number outside 0..255.
    """
    if not isinstance(robot_id, int) or robot_id < 0 or robot_id > 255:
        raise ValueError("robot_id must be an int in 0..255 (255 = broadcast), got " + repr(robot_id))
    if not isinstance(seq, int) or seq < 0 or seq > 255:
        raise ValueError("seq must be an int in 0..255, got " + repr(seq))
    left = _speed_to_int(left_mm_s, "left_mm_s") & 0xFFFF
    right = _speed_to_int(right_mm_s, "right_mm_s") & 0xFFFF
    buf = bytearray(FRAME_LEN)
    buf[0] = START_BYTE
    buf[1] = robot_id
    buf[2] = left & 0xFF
    buf[3] = left >> 8
    buf[4] = right & 0xFF
    buf[5] = right >> 8
    buf[6] = seq
    buf[7] = crc8(buf, 1, 7)
    return bytes(buf)


def encode_stop_all(seq):
    """Broadcast frame with zero speeds: every car stops."""
    return encode(BROADCAST_ID, 0, 0, seq)


def _int16(low, high):
    value = low | (high << 8)
    if value >= 0x8000:
        value -= 0x10000
    return value


class Decoder:
    """Streaming frame decoder: ``feed(data)`` returns the list of valid frames completed by it.

    Counters (never reset by the decoder itself):

    - ``frames``: valid frames returned so far;
    - ``bad_bytes``: bytes skipped while searching for a start byte;
    - ``bad_checksums``: candidate frames whose checksum failed (their start byte is counted in
      ``bad_bytes`` too and the search restarts at the next byte, so a corrupted frame cannot
      hide the real frame behind it).
    """

    def __init__(self):
        self._buf = bytearray()
        self.frames = 0
        self.bad_bytes = 0
        self.bad_checksums = 0

    def feed(self, data):
        out = []
        buf = self._buf
        buf.extend(data)
        i = 0
        n = len(buf)
        while True:
            # Skip to the next start byte.
            while i < n and buf[i] != START_BYTE:
                i += 1
                self.bad_bytes += 1
            if n - i < FRAME_LEN:
                break
            if crc8(buf, i + 1, i + 7) == buf[i + 7]:
                out.append(Frame(
                    buf[i + 1],
                    _int16(buf[i + 2], buf[i + 3]),
                    _int16(buf[i + 4], buf[i + 5]),
                    buf[i + 6],
                ))
                self.frames += 1
                i += FRAME_LEN
            else:
                self.bad_checksums += 1
                self.bad_bytes += 1
                i += 1
        # Keep only the unfinished tail (MicroPython bytearrays lack slice deletion on some ports).
        self._buf = bytearray(buf[i:])
        return out

    def pending(self):
        """Number of bytes held back waiting for the rest of a frame."""
        return len(self._buf)
