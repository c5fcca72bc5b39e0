"""Frames shared by the host, the bridge micro:bit and the cars (protocol version 2).

This one file runs unchanged on CPython (host) and on MicroPython (micro:bit): it uses no
numpy, no ``struct``, no dataclasses, no type annotations and no f-strings. On the micro:bit
copy it beside ``bridge.py`` / ``car.py`` (``ufs put protocol.py`` with ``microfs``).

Framing after MAVLink v2: a start byte, the payload length, the protocol version, a sequence
number, a message type, the payload and a CRC-16 seeded per message type. Integers are
little-endian, speeds two's complement::

    | offset | size | field        | range / meaning                                       |
    |--------|------|--------------|-------------------------------------------------------|
    | 0      | 1    | start byte   | 0xFD                                                  |
    | 1      | 1    | length       | payload bytes LEN: 5 (wheels), 7 (status)             |
    | 2      | 1    | version      | 2 (VERSION); a frame of another version is refused    |
    | 3      | 1    | sequence     | 0..255, +1 per frame sent, wraps                      |
    | 4      | 1    | message type | 1 = wheels (host -> cars), 2 = status (bridge -> host)|
    | 5      | LEN  | payload      | see below                                             |
    | 5+LEN  | 2    | checksum     | CRC-16 over bytes 1..4+LEN, then CRC_EXTRA[type]      |

Wheels payload (type 1, 5 bytes): robot id (0..254 one car; 255 = broadcast, every car obeys),
left speed int16 [mm/s], right speed int16 [mm/s]; the frame is 12 bytes (FRAME_LEN).
Status payload (type 2, 7 bytes, the bridge's heartbeat and acknowledgement, STATUS_FRAME_LEN
= 14): ack_seq (sequence of the last valid wheels frame the bridge got from the host), frames_in
uint16 (valid wheels frames received, wraps), bad_bytes uint16 (bytes the bridge's decoder
threw away, wraps), silent (time since the bridge last put a frame on the radio, in 10 ms,
255 = 2.55 s or more), flags (bit 0: a frame of another protocol version was refused).

The checksum is CRC-16/CCITT-FALSE (polynomial 0x1021, initial value 0xFFFF, no reflection,
no final XOR; ``binascii.crc_hqx`` on CPython, the table below on MicroPython) over the
length, version, sequence, type and payload bytes, continued over one CRC_EXTRA byte of the
message type (as MAVLink's CRC_EXTRA: the bytes of one message type read as another type of
the same length fail). A message id keeps its CRC_EXTRA byte in every later protocol version
(a new layout raises the version instead), so a decoder can check a frame of another version
and refuse it loudly (``Decoder.foreign_versions``) instead of dropping it as noise.

Garbage acceptance: a random byte is a start byte with probability 2^-8; the length must match
the message type (2 of 2^16 pairs), the version must be 2 (2^-8) and the checksum must match
(2^-16): 2^-47 = 7.1e-15 accepted frames per random byte, one per 1.4e14 bytes. Random bytes
pass as a frame of another version (refused: nothing is driven, a car stops and shows it)
with about 2^-39 = 1.8e-12 per byte.

``Decoder`` takes any byte stream (serial line or radio packets), resynchronises on the start
byte, returns only frames whose checksum holds and counts what it had to throw away. It never
raises on garbage. After a candidate frame fails (truncated, corrupted) the search restarts at
the byte after its start byte, and a candidate whose checksum holds is still refused when a
valid frame starts inside it (a truncated frame's header followed by the next frame's bytes can
match the checksum by chance, 2^-16): no valid frame is lost behind a truncated one.

One file by necessity: it is copied as it is onto the micro:bit, so the encoder, the decoder and the
CRC travel together.
"""

try:
    from binascii import crc_hqx as _crc_hqx  # CPython: the same CRC in C
except ImportError:  # MicroPython
    _crc_hqx = None

START_BYTE = 0xFD
VERSION = 2
BROADCAST_ID = 255
MSG_WHEELS = 1
MSG_STATUS = 2
HEADER_LEN = 5
CRC_LEN = 2
WHEELS_LEN = 5
STATUS_LEN = 7
FRAME_LEN = HEADER_LEN + WHEELS_LEN + CRC_LEN
STATUS_FRAME_LEN = HEADER_LEN + STATUS_LEN + CRC_LEN
MAX_FRAME_LEN = STATUS_FRAME_LEN
# Payload length and CRC_EXTRA byte of each message type (fixed for a type id forever).
PAYLOAD_LEN = {MSG_WHEELS: WHEELS_LEN, MSG_STATUS: STATUS_LEN}
CRC_EXTRA = {MSG_WHEELS: 0x5B, MSG_STATUS: 0xC6}
STATUS_FOREIGN_VERSION = 0x01  # status flags bit 0: a frame of another version was refused
# Radio settings shared by bridge.py and car.py (micro:bit ``radio.config``); every car and the
# bridge of one arena must use the same group. A packet carries up to 5 wheels frames.
RADIO_GROUP = 42
RADIO_PACKET_LEN = 64
SPEED_MIN_MM_S = -32768
SPEED_MAX_MM_S = 32767

_STX = bytes((START_BYTE,))
_EXTRA = {}
for _t in CRC_EXTRA:
    _EXTRA[_t] = bytes((CRC_EXTRA[_t],))
# 1 at the index of every length some message type uses (a quick first test of a header).
_LEN_OK = bytearray(256)
for _t in PAYLOAD_LEN:
    _LEN_OK[PAYLOAD_LEN[_t]] = 1


def _make_table():
    table = []
    for i in range(256):
        c = i << 8
        for _ in range(8):
            if c & 0x8000:
                c = ((c << 1) ^ 0x1021) & 0xFFFF
            else:
                c = (c << 1) & 0xFFFF
        table.append(c)
    return table


_TABLE = _make_table()


def crc16_table(data, crc=0xFFFF):
    """CRC-16/CCITT-FALSE of ``data`` continuing from ``crc``, table-driven (MicroPython)."""
    table = _TABLE
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ table[(crc >> 8) ^ b]
    return crc


def crc16(data, crc=0xFFFF):
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF): ``crc16(b"123456789") == 0x29B1``."""
    if _crc_hqx is not None:
        return _crc_hqx(data, crc)
    return crc16_table(data, crc)


def frame_crc(frame, msg_type, payload_len):
    """The checksum of a frame: CRC-16 over bytes 1..4+LEN, then the type's CRC_EXTRA byte."""
    return crc16(_EXTRA[msg_type], crc16(frame[1:HEADER_LEN + payload_len]))


def _check_int(value, name, low, high, meaning=""):
    # bool is an int subclass: True would pass as 1.
    if isinstance(value, bool) or not isinstance(value, int) or value < low or value > high:
        raise ValueError(name + " must be an int in " + str(low) + ".." + str(high) + meaning
                         + ", got " + repr(value))
    return value


def _speed_to_int(value, name):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(name + " must be a number of mm/s, got " + repr(value))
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
    """One decoded wheels command: ``robot_id``, ``left_mm_s``, ``right_mm_s``, ``seq``."""

    def __init__(self, robot_id, left_mm_s, right_mm_s, seq):
        self.robot_id = robot_id
        self.left_mm_s = left_mm_s
        self.right_mm_s = right_mm_s
        self.seq = seq

    def is_broadcast(self):
        return self.robot_id == BROADCAST_ID

    def is_stop(self):
        return self.left_mm_s == 0 and self.right_mm_s == 0

    def encode(self):
        return encode(self.robot_id, self.left_mm_s, self.right_mm_s, self.seq)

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


class Status:
    """The bridge's report (see the module docstring): ``seq``, ``ack_seq``, ``frames_in``,
    ``bad_bytes``, ``silent_ms`` (a multiple of 10, 2550 = 2.55 s or more), ``flags``."""

    def __init__(self, seq, ack_seq, frames_in, bad_bytes, silent_ms, flags):
        self.seq = seq
        self.ack_seq = ack_seq
        self.frames_in = frames_in
        self.bad_bytes = bad_bytes
        self.silent_ms = silent_ms
        self.flags = flags

    def foreign_version(self):
        return bool(self.flags & STATUS_FOREIGN_VERSION)

    def __eq__(self, other):
        return isinstance(other, Status) and (
            self.seq, self.ack_seq, self.frames_in, self.bad_bytes, self.silent_ms, self.flags
        ) == (other.seq, other.ack_seq, other.frames_in, other.bad_bytes, other.silent_ms,
              other.flags)

    def __repr__(self):
        return "Status(seq=%d, ack_seq=%d, frames_in=%d, bad_bytes=%d, silent_ms=%d, flags=%d)" % (
            self.seq, self.ack_seq, self.frames_in, self.bad_bytes, self.silent_ms, self.flags)


def _frame(msg_type, seq, payload, version=VERSION):
    # bytes concatenation only: bytearray slice assignment is missing on some MicroPython ports
    head = bytes((START_BYTE, len(payload), version, seq, msg_type)) + payload
    crc = crc16(_EXTRA[msg_type], crc16(head[1:]))
    return head + bytes((crc & 0xFF, crc >> 8))


def encode(robot_id, left_mm_s, right_mm_s, seq, version=VERSION):
    """Pack one wheels command into a 12-byte frame (see the module table).

    Speeds are rounded to whole mm/s. Raises ValueError for an id that is not an int in
    0..255 (a bool is refused), a speed that is NaN, infinite or outside int16, or a sequence
    number outside 0..255. ``version`` is for tests of the version check only.
    """
    _check_int(robot_id, "robot_id", 0, 255, " (255 = broadcast)")
    _check_int(seq, "seq", 0, 255)
    _check_int(version, "version", 0, 255)
    left = _speed_to_int(left_mm_s, "left_mm_s") & 0xFFFF
    right = _speed_to_int(right_mm_s, "right_mm_s") & 0xFFFF
    return _frame(MSG_WHEELS, seq, bytes((robot_id, left & 0xFF, left >> 8, right & 0xFF,
                                          right >> 8)), version)


def encode_stop_all(seq):
    """Broadcast frame with zero speeds: every car stops."""
    return encode(BROADCAST_ID, 0, 0, seq)


def encode_status(seq, ack_seq, frames_in, bad_bytes, silent_ms, flags=0, version=VERSION):
    """The bridge's 14-byte status frame; counters wrap at 2^16, ``silent_ms`` saturates."""
    _check_int(seq, "seq", 0, 255)
    _check_int(ack_seq, "ack_seq", 0, 255)
    _check_int(flags, "flags", 0, 255)
    silent = silent_ms // 10
    if silent > 255:
        silent = 255
    if silent < 0:
        silent = 0
    frames_in &= 0xFFFF
    bad_bytes &= 0xFFFF
    return _frame(MSG_STATUS, seq, bytes((ack_seq, frames_in & 0xFF, frames_in >> 8,
                                          bad_bytes & 0xFF, bad_bytes >> 8, silent, flags)),
                  version)


# Protocol version 1 (before this one): 8-byte frames 0xA5, robot id, left int16, right int16,
# sequence, CRC-8 (poly 0x07) over bytes 1..6, no version field. Firmware of this version
# recognises a stream of them so it can refuse an old host (or old bridge) loudly.
LEGACY_START_BYTE = 0xA5
LEGACY_FRAME_LEN = 8


def _crc8(data):
    crc = 0
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def looks_like_legacy(data, frames=2):
    """True when ``data`` holds ``frames`` back-to-back version-1 frames whose CRC-8 holds
    (random bytes: about 2^-32 per byte for two). Never raises."""
    data = bytes(data)
    start = data.find(bytes((LEGACY_START_BYTE,)))
    while 0 <= start <= len(data) - frames * LEGACY_FRAME_LEN:
        ok = True
        for k in range(frames):
            f = data[start + k * LEGACY_FRAME_LEN:start + (k + 1) * LEGACY_FRAME_LEN]
            if f[0] != LEGACY_START_BYTE or _crc8(f[1:7]) != f[7]:
                ok = False
                break
        if ok:
            return True
        start = data.find(bytes((LEGACY_START_BYTE,)), start + 1)
    return False


def _int16(low, high):
    value = low | (high << 8)
    if value >= 0x8000:
        value -= 0x10000
    return value


class Decoder:
    """Streaming frame decoder: ``feed(data)`` returns the frames completed by it.

    ``accept``: the message types returned (``Frame`` for wheels, ``Status`` for status);
    valid frames of other types are counted in ``other`` and dropped.

    Counters (never reset by the decoder itself):

    - ``frames``: valid frames returned so far;
    - ``bad_bytes``: bytes skipped while searching for a frame (each refused candidate's start
      byte counts once; the search restarts at the next byte);
    - ``bad_headers``: candidates whose length does not match their message type;
    - ``bad_checksums``: candidates whose checksum failed, or that hid a valid frame;
    - ``foreign_versions``: frames with a valid checksum but another protocol version (refused
      loudly: ``last_foreign_version`` says which); ``other``: see ``accept``.
    """

    def __init__(self, accept=(MSG_WHEELS,)):
        self.accept = tuple(accept)
        self._buf = b""
        self.frames = 0
        self.bad_bytes = 0
        self.bad_headers = 0
        self.bad_checksums = 0
        self.foreign_versions = 0
        self.last_foreign_version = None
        self.other = 0

    def _check(self, buf, i, n):
        """Candidate at ``i``: its length when valid, 0: bad header, -1: incomplete, -2: bad
        checksum."""
        if i + 1 >= n:
            return -1
        plen = buf[i + 1]
        if not _LEN_OK[plen]:
            return 0
        if i + HEADER_LEN > n:
            return -1
        msg = buf[i + 4]
        if PAYLOAD_LEN.get(msg) != plen:
            return 0
        end = i + HEADER_LEN + plen + CRC_LEN
        if end > n:
            return -1
        crc = crc16(_EXTRA[msg], crc16(buf[i + 1:end - CRC_LEN]))
        if crc != buf[end - 2] | (buf[end - 1] << 8):
            return -2
        return end - i

    def feed(self, data):
        out = []
        buf = self._buf + bytes(data) if self._buf else bytes(data)
        n = len(buf)
        i = 0
        framed = 0  # bytes of whole frames (returned, foreign or other); the rest is bad
        bad_headers = 0
        find = buf.find
        len_ok = _LEN_OK
        while True:
            i = find(_STX, i)
            if i < 0:
                i = n
                break
            if i + 1 < n and not len_ok[buf[i + 1]]:
                bad_headers += 1  # the quick test: no message type has this length
                i += 1
                continue
            length = self._check(buf, i, n)
            if length == -1:
                break  # wait for the rest of this candidate
            if length <= 0:
                if length == 0:
                    bad_headers += 1
                else:
                    self.bad_checksums += 1
                i += 1
                continue
            # A valid frame starting inside this one wins: this one is a truncated frame's
            # header completed by chance with the next frame's bytes.
            hidden = 0
            k = find(_STX, i + 1, i + length)
            while k >= 0:
                inner = self._check(buf, k, n)
                if inner > 0 or inner == -1:
                    hidden = inner
                    break
                k = find(_STX, k + 1, i + length)
            if hidden < 0:
                break  # decide when the inner candidate is complete
            if hidden > 0:
                self.bad_checksums += 1
                i += 1
                continue
            version = buf[i + 2]
            msg = buf[i + 4]
            framed += length
            if version != VERSION:
                self.foreign_versions += 1
                self.last_foreign_version = version
            elif msg not in self.accept:
                self.other += 1
            else:
                p = i + HEADER_LEN
                if msg == MSG_WHEELS:
                    out.append(Frame(buf[p], _int16(buf[p + 1], buf[p + 2]),
                                     _int16(buf[p + 3], buf[p + 4]), buf[i + 3]))
                else:
                    out.append(Status(buf[i + 3], buf[p], buf[p + 1] | (buf[p + 2] << 8),
                                      buf[p + 3] | (buf[p + 4] << 8), 10 * buf[p + 5],
                                      buf[p + 6]))
                self.frames += 1
            i += length
        self.bad_bytes += i - framed
        self.bad_headers += bad_headers
        self._buf = buf[i:]
        return out

    def pending(self):
        """Number of bytes held back waiting for the rest of a frame."""
        return len(self._buf)
