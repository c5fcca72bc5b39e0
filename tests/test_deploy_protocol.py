"""Wheel-speed frame encoding/decoding (mrt_deploy/protocol.py) and its MicroPython subset."""

import ast
import random
import re
from pathlib import Path

import pytest

from mrt_deploy import protocol
from mrt_deploy.protocol import BROADCAST_ID, FRAME_LEN, Decoder, Frame, encode, encode_stop_all

DEPLOY = Path(protocol.__file__).parent
MICROPYTHON_FILES = [DEPLOY / "protocol.py", DEPLOY / "firmware" / "car.py",
                     DEPLOY / "firmware" / "bridge.py"]


def test_round_trip_signed_speeds_and_layout():
    data = encode(7, -250, 1234, 200)
    assert len(data) == FRAME_LEN == 8
    assert data[0] == protocol.START_BYTE and data[1] == 7 and data[6] == 200
    assert int.from_bytes(data[2:4], "little", signed=True) == -250
    assert int.from_bytes(data[4:6], "little", signed=True) == 1234
    assert data[7] == protocol.crc8(data, 1, 7)
    assert Decoder().feed(data) == [Frame(7, -250, 1234, 200)]


def test_extreme_values_and_rounding():
    frames = Decoder().feed(encode(0, -32768, 32767, 255) + encode(254, 10.6, -10.4, 0))
    assert frames == [Frame(0, -32768, 32767, 255), Frame(254, 11, -10, 0)]


@pytest.mark.parametrize("kwargs, word", [
    (dict(robot_id=256, left_mm_s=0, right_mm_s=0, seq=0), "robot_id"),
    (dict(robot_id=1, left_mm_s=float("nan"), right_mm_s=0, seq=0), "NaN"),
    (dict(robot_id=1, left_mm_s=0, right_mm_s=40000, seq=0), "int16"),
    (dict(robot_id=1, left_mm_s=0, right_mm_s=float("inf"), seq=0), "right_mm_s"),
    (dict(robot_id=1, left_mm_s=0, right_mm_s=0, seq=256), "seq"),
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
    bad[3] ^= 0x40  # flip a speed bit: checksum no longer matches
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
    rows = re.findall(r"^\s*\|\s*(\d+)\s*\|\s*(\d+)\s*\|\s*([a-z ]+?)\s*\|", doc, re.M)
    assert [(int(o), int(s)) for o, s, _ in rows] == [(0, 1), (1, 1), (2, 2), (4, 2), (6, 1), (7, 1)]
    assert sum(int(s) for _, s, _ in rows) == FRAME_LEN
    assert "0xA5" in doc and protocol.START_BYTE == 0xA5
    assert "255 = broadcast" in doc and BROADCAST_ID == 255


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
