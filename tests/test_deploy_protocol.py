"""Wheel-speed frame encoding/decoding (mrt_deploy/protocol.py) and its MicroPython subset."""

import ast
import random
import re
from pathlib import Path

import pytest

from mrt_deploy import protocol
from mrt_deploy.protocol import BROADCAST_ID, FRAME_LEN, Decoder, Frame, encode, encode_stop_all

from _benchmarks import load_benchmark

DEPLOY = Path(protocol.__file__).parent
MICROPYTHON_FILES = [DEPLOY / "protocol.py", DEPLOY / "firmware" / "car.py",
                     DEPLOY / "firmware" / "bridge.py"]


def test_round_trip_signed_speeds_and_layout():
    data = encode(7, -250, 1234, 200)
    assert len(data) == FRAME_LEN == 12
    assert data[0] == protocol.START_BYTE == 0xFD
    assert (data[1], data[2], data[3], data[4]) == (5, protocol.VERSION, 200, protocol.MSG_WHEELS)
    assert data[5] == 7
    assert int.from_bytes(data[6:8], "little", signed=True) == -250
    assert int.from_bytes(data[8:10], "little", signed=True) == 1234
    crc = protocol.crc16(bytes([protocol.CRC_EXTRA[protocol.MSG_WHEELS]]), protocol.crc16(data[1:10]))
    assert int.from_bytes(data[10:12], "little") == crc
    assert Decoder().feed(data) == [Frame(7, -250, 1234, 200)]


def test_extreme_values_and_rounding():
    frames = Decoder().feed(encode(0, -32768, 32767, 255) + encode(254, 10.6, -10.4, 0))
    assert frames == [Frame(0, -32768, 32767, 255), Frame(254, 11, -10, 0)]


@pytest.mark.parametrize("kwargs, word", [
    (dict(robot_id=256, left_mm_s=0, right_mm_s=0, seq=0), "robot_id"),
    (dict(robot_id=True, left_mm_s=0, right_mm_s=0, seq=0), "robot_id"),
    (dict(robot_id=1.0, left_mm_s=0, right_mm_s=0, seq=0), "robot_id"),
    (dict(robot_id="1", left_mm_s=0, right_mm_s=0, seq=0), "robot_id"),
    (dict(robot_id=1, left_mm_s=float("nan"), right_mm_s=0, seq=0), "NaN"),
    (dict(robot_id=1, left_mm_s=0, right_mm_s=40000, seq=0), "int16"),
    (dict(robot_id=1, left_mm_s=0, right_mm_s=float("inf"), seq=0), "right_mm_s"),
    (dict(robot_id=1, left_mm_s="10", right_mm_s=0, seq=0), "left_mm_s"),
    (dict(robot_id=1, left_mm_s=0, right_mm_s=0, seq=256), "seq"),
    (dict(robot_id=1, left_mm_s=0, right_mm_s=0, seq=False), "seq"),
])
def test_encode_rejects_bad_input_with_named_field(kwargs, word):
    with pytest.raises(ValueError, match=word):
        encode(**kwargs)


def test_stop_all_is_zero_broadcast():
    (frame,) = Decoder().feed(encode_stop_all(9))
    assert frame.robot_id == BROADCAST_ID and frame.is_broadcast() and frame.is_stop()


def test_garbage_is_skipped_and_counted():
    garbage = bytes([0x00, 0x13, 0xFF, 0x42, 0x99])
    d = Decoder()
    frames = d.feed(garbage + encode(1, 10, 20, 1) + garbage + encode(2, -5, 5, 2))
    assert frames == [Frame(1, 10, 20, 1), Frame(2, -5, 5, 2)]
    assert d.bad_bytes == 2 * len(garbage) and d.bad_checksums == 0 and d.frames == 2


def test_corrupted_frame_is_rejected_and_the_next_one_recovered():
    bad = bytearray(encode(3, 100, 100, 5))
    bad[7] ^= 0x40  # flip a speed bit: checksum no longer matches
    d = Decoder()
    frames = d.feed(bytes(bad) + encode(3, 0, 0, 6))
    assert frames == [Frame(3, 0, 0, 6)]
    assert d.bad_checksums >= 1


def test_garbage_containing_start_bytes_and_byte_by_byte_feeding():
    rng = random.Random(0)
    wanted = [Frame(rng.randrange(255), rng.randrange(-999, 999), rng.randrange(-999, 999), i)
              for i in range(50)]
    stream = bytearray()
    for f in wanted:
        stream += bytes([protocol.START_BYTE, rng.randrange(256), protocol.START_BYTE])
        stream += encode(f.robot_id, f.left_mm_s, f.right_mm_s, f.seq)
    d = Decoder()
    got = []
    for b in stream:  # a serial line may deliver one byte at a time
        got += d.feed(bytes([b]))
    assert got == wanted
    assert d.bad_bytes == 3 * len(wanted) and d.pending() == 0


def test_random_noise_never_raises():
    rng = random.Random(1)
    d = Decoder()
    for _ in range(200):
        d.feed(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40))))
    assert d.bad_bytes > 0
    assert d.feed(encode(4, 1, 2, 3))[-1] == Frame(4, 1, 2, 3)


def test_docstring_table_matches_encoding():
    doc = protocol.__doc__
    rows = re.findall(r"^\s*\|\s*([\d+A-Z]+)\s*\|\s*([\dA-Z]+)\s*\|\s*([a-z ]+?)\s*\|", doc, re.M)
    assert [(o, s) for o, s, _ in rows] == [("0", "1"), ("1", "1"), ("2", "1"), ("3", "1"),
                                            ("4", "1"), ("5", "LEN"), ("5+LEN", "2")]
    assert protocol.HEADER_LEN == 5 and protocol.CRC_LEN == 2
    assert FRAME_LEN == 5 + protocol.WHEELS_LEN + 2 and protocol.STATUS_FRAME_LEN == 5 + 7 + 2
    assert "0xFD" in doc and protocol.START_BYTE == 0xFD
    assert "255 = broadcast" in doc and BROADCAST_ID == 255
    assert "2^-47 = 7.1e-15" in doc and 2.0 ** -47 == pytest.approx(7.1e-15, rel=0.01)


@pytest.mark.parametrize("path", MICROPYTHON_FILES, ids=lambda p: p.name)
def test_micropython_subset(path):
    """No f-strings, annotations, dataclasses, numpy, typing or struct in code the
    micro:bit runs (MicroPython on the micro:bit lacks or limits them)."""
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        assert not isinstance(node, (ast.JoinedStr, ast.AnnAssign)), f"{path.name}:{node.lineno}"
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            assert node.returns is None, f"{path.name}:{node.lineno} return annotation"
            for a in node.args.args + node.args.kwonlyargs:
                assert a.annotation is None, f"{path.name}:{node.lineno} annotated argument"
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            names = [a.name for a in node.names] + [getattr(node, "module", None) or ""]
            for banned in ("numpy", "dataclasses", "typing", "struct", "__future__"):
                assert not any(n == banned or n.startswith(banned + ".") for n in names), \
                    f"{path.name} imports {banned}"


# -- issue 11: a link that garbage cannot drive ---------------------------------------------
def test_crc16_check_value_and_table_matches_binascii():
    """CRC-16/CCITT-FALSE: the catalogue's check value, and the MicroPython table path gives
    exactly what binascii.crc_hqx gives on CPython."""
    assert protocol.crc16(b"123456789") == 0x29B1 == protocol.crc16_table(b"123456789")
    rng = random.Random(2)
    for _ in range(300):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 40)))
        seed = rng.randrange(65536)
        assert protocol.crc16_table(data, seed) == protocol.crc16(data, seed)


def test_crc_is_seeded_per_message_type():
    """A wheels payload relabelled as another type of the same length fails (CRC_EXTRA)."""
    frame = bytearray(encode(1, 100, 100, 3))
    assert len(set(protocol.CRC_EXTRA.values())) == len(protocol.CRC_EXTRA)
    protocol.PAYLOAD_LEN[99] = protocol.WHEELS_LEN  # a hypothetical type with the same length
    protocol.CRC_EXTRA[99] = 0x17
    protocol._EXTRA[99] = bytes([0x17])
    try:
        frame[4] = 99
        d = Decoder(accept=(protocol.MSG_WHEELS, 99))
        assert d.feed(bytes(frame)) == [] and d.bad_checksums == 1
    finally:
        for table in (protocol.PAYLOAD_LEN, protocol.CRC_EXTRA, protocol._EXTRA):
            del table[99]


def computed_garbage_rate_per_byte():
    """Exact probability that a random byte starts an accepted frame: start byte, then the
    (length, version, type) triples that pass, counted over all 2^24, then the 2^-16 CRC."""
    passing = sum(1 for msg, n in protocol.PAYLOAD_LEN.items() if msg in protocol.PAYLOAD_LEN)
    return (1 / 256) * (passing / 2 ** 16) * (1 / 256) * 2.0 ** -16


def test_garbage_acceptance_computed_below_1e_9_and_measured_on_1e7_bytes():
    rate = computed_garbage_rate_per_byte()
    assert rate == pytest.approx(2.0 ** -47) and rate < 1e-9
    data = random.Random(11).randbytes(10 ** 7)
    d = Decoder(accept=(protocol.MSG_WHEELS, protocol.MSG_STATUS))
    frames = []
    for k in range(0, len(data), 65536):
        frames += d.feed(data[k:k + 65536])
    assert frames == [] and d.foreign_versions == 0
    assert d.bad_bytes + d.pending() == len(data)
    # the candidates were looked at: about one start byte per 256 random bytes
    assert 0.8 * len(data) / 256 < d.bad_headers + d.bad_checksums < 1.2 * len(data) / 256


def test_no_valid_frame_lost_after_a_truncated_one():
    """200,000 frames, half of them preceded by a truncated copy (1..11 bytes): every valid
    frame comes out, in order, and nothing else (the CRC-8 decoder lost 95 of 20,000); the
    stream is benchmarks/link_faults.py's (`truncation`, which measures it on 10^6 frames)."""
    t = load_benchmark("link_faults").truncation(200_000)
    assert t["in_order"], t  # the decoded frames, encoded again, are the valid frames in order
    assert t["pending"] == 0


def test_a_checksum_collision_behind_a_truncated_header_is_refused():
    """Craft the 2^-16 case: a frame cut after 7 bytes whose checksum the next frame's bytes
    happen to complete. The decoder must return the real frame, not the spurious one."""
    nxt = encode(2, 0, 0, 9)
    head = None
    for seq in range(256):
        for robot in range(255):
            for low in range(256):
                h = bytes([0xFD, 5, protocol.VERSION, seq, protocol.MSG_WHEELS, robot, low])
                cand = h + nxt[:5]
                if int.from_bytes(cand[10:12], "little") == protocol.frame_crc(
                        cand, protocol.MSG_WHEELS, protocol.WHEELS_LEN):
                    head = h
                    break
            if head:
                break
        if head:
            break
    assert head is not None
    # (head + nxt[:5] is a 12-byte frame whose checksum holds: the loops above found it so)
    d = Decoder()
    assert d.feed(head + nxt) == [Frame(2, 0, 0, 9)]
    assert d.bad_checksums >= 1


def test_foreign_protocol_version_is_refused_loudly():
    """A frame of version 3 with a valid checksum drives nothing and is counted as such, so
    the firmware can show it (a car with this firmware refuses a newer host's frames)."""
    d = Decoder()
    assert d.feed(encode(1, 100, 100, 0, version=3) + encode(1, 5, 5, 1)) == [Frame(1, 5, 5, 1)]
    assert d.foreign_versions == 1 and d.last_foreign_version == 3 and d.bad_checksums == 0
    assert Decoder().feed(encode(1, 100, 100, 0, version=1)) == []


def test_status_frames_round_trip_and_are_not_wheels():
    st = protocol.encode_status(4, 200, 70_000, 12, 1234, protocol.STATUS_FOREIGN_VERSION)
    assert len(st) == protocol.STATUS_FRAME_LEN
    d = Decoder(accept=(protocol.MSG_STATUS,))
    (s,) = d.feed(st)
    assert s == protocol.Status(4, 200, 70_000 - 65536, 12, 1230, 1) and s.foreign_version()
    assert protocol.encode_status(0, 0, 0, 0, 99_999)[10] == 255  # silence saturates at 2.55 s
    wheels = Decoder()
    assert wheels.feed(st) == [] and wheels.other == 1


LEGACY_FRAME = bytes([0xA5, 1, 100, 0, 100, 0, 7, 0x00])  # the old 8-byte CRC-8 layout


@pytest.mark.parametrize("name, data", [
    ("all start bytes", b"\xfd" * 2 ** 20),
    ("all old start bytes", b"\xa5" * 2 ** 20),
    ("random", random.Random(3).randbytes(2 ** 20)),
    ("start + length", b"\xfd\x05" * 2 ** 19),
    ("valid headers, bad checksums", b"\xfd\x05\x02\x00\x01" * (2 ** 20 // 5)),
    ("valid frames", b"".join(encode(i % 3, i % 400, -(i % 400), i % 256)
                              for i in range(2 ** 20 // FRAME_LEN))),
])
def test_decoder_throughput_at_least_1_mb_per_s(name, data):
    """>= 1 MB/s on any input (the CRC-8 decoder took 22 s for 4 MiB of its start byte)."""
    import time

    d = Decoder()
    t0 = time.perf_counter()
    for k in range(0, len(data), 4096):
        d.feed(data[k:k + 4096])
    rate = len(data) / (time.perf_counter() - t0) / 1e6
    assert rate >= 1.0, f"{name}: {rate:.2f} MB/s"
