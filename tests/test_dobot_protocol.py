"""Tests of the Dobot Magician wire protocol (``hal/dobot/protocol.py``).

Expected frames are written out byte by byte or built here with ``struct`` and the checksum
definition from ``shared/reference/dobot-magician.md`` (id + ctrl + params + checksum == 0 mod 256),
never with the encoder under test. Every malformed input must raise ``ProtocolError`` and nothing
else: ``pytest.raises(ProtocolError)`` lets any other exception through as a failure.
"""

from __future__ import annotations

import re
import struct

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from hal.arm import Alarm
from hal.dobot.protocol import (
    ALARM_NAMES,
    COMMANDS,
    MAX_LEN,
    MAX_PARAMS,
    Frame,
    PtpMode,
    StreamDecoder,
    alarm,
    checksum,
    decode_alarms,
    decode_frame,
    encode_alarms,
    encode_frame,
    matches,
    parse_reply,
    parse_request,
    reply,
    request,
    spec_for,
)
from hal.errors import ProtocolError

FAST = settings(max_examples=100, deadline=None)
FUZZ = settings(max_examples=150, deadline=None)


# ---------------------------------------------------------------------------------------------
# Independent helpers (they do not use the module under test)
# ---------------------------------------------------------------------------------------------
def _cs(body: bytes) -> int:
    """The byte that makes ``sum(body) + byte`` a multiple of 256 (body = id, ctrl, params)."""
    return (256 - sum(body) % 256) % 256


def _wire(cmd_id: int, ctrl: int, params: bytes = b"") -> bytes:
    body = bytes([cmd_id, ctrl]) + bytes(params)
    return b"\xaa\xaa" + bytes([len(body)]) + body + bytes([_cs(body)])


def _wire_of(frame: Frame) -> bytes:
    return _wire(frame.id, frame.ctrl, frame.params)


def _valid_end(stream: bytes, i: int) -> int | None:
    """End index of the complete valid frame starting at ``i`` of ``stream``, else None."""
    if stream[i : i + 2] != b"\xaa\xaa" or len(stream) < i + 3:
        return None
    length = stream[i + 2]
    if not 2 <= length <= 169:
        return None
    end = i + 4 + length
    if end > len(stream) or sum(stream[i + 3 : end]) % 256 != 0:
        return None
    return end


def _spans_out_of(stream: bytes, start: int, stop: int) -> bool:
    """Whether a valid frame starts in ``stream[start:stop]`` and reaches past ``stop``.

    That frame really is valid on the wire, so no decoder can tell it from a real one: the one
    case where garbage legitimately hides the frames after it.
    """
    for i in range(start, stop):
        end = _valid_end(stream, i)
        if end is not None and end > stop:
            return True
    return False


def _has_embedded_frame(wire: bytes) -> bool:
    """Whether a complete valid frame lies inside ``wire`` after its first byte and before its
    last one. Cut just after it, the bytes are identical to "truncated frame + valid frame", which
    the decoder must (and does) deliver at once, so such a frame cannot survive every chunking."""
    head = wire[:-1]
    return any(_valid_end(head, i) is not None for i in range(1, len(head)))


def _feed(stream: bytes, cuts=()) -> tuple[list[Frame], StreamDecoder]:
    """Feed ``stream`` in the chunks given by ``cuts``, checking invariants after every feed."""
    dec = StreamDecoder()
    out: list[Frame] = []
    bounds = sorted({c for c in cuts if 0 < c < len(stream)})
    fed = 0
    for a, b in zip([0, *bounds], [*bounds, len(stream)], strict=True):
        got = dec.feed(stream[a:b])
        assert isinstance(got, list)
        out += got
        fed += b - a
        # memory stays bounded: at most one incomplete candidate frame is held back
        assert 0 <= dec.pending <= MAX_LEN + 3
        # every byte fed is in exactly one place: dropped, in a frame, or pending
        assert dec.dropped + sum(len(f.params) + 6 for f in out) + dec.pending == fed
    return out, dec


def _is_subsequence(needles: list, hay: list) -> bool:
    it = iter(hay)
    return all(any(n == h for h in it) for n in needles)


frames_st = st.builds(
    Frame, st.integers(0, 255), st.integers(0, 255), st.binary(max_size=MAX_PARAMS)
)
_byte = st.one_of(st.integers(0, 255), st.just(0xAA), st.sampled_from([0x00, 0x02, 0x03, 0x13]))
garbage_st = st.lists(_byte, max_size=60).map(bytes)  # header-rich: AA AA len ... is common


def _cuts(data, n: int):
    return data.draw(st.lists(st.integers(0, n), max_size=10), label="cuts")


# ---------------------------------------------------------------------------------------------
# Checksum and reference frames
# ---------------------------------------------------------------------------------------------
GET_POSE = bytes.fromhex("AA AA 02 0A 00 F6")
# len 0x13 = id + ctrl + 17 parameter bytes: mode 01, x = 250.0f (00 00 7A 43), y, z, r = 12 zeros
SET_PTP_MOVJ_250 = bytes.fromhex("AA AA 13 54 03 01 00 00 7A 43" + " 00" * 12 + " EB")


def test_reference_frames_are_consistent():
    assert len(SET_PTP_MOVJ_250) == 0x13 + 4
    assert _wire(84, 3, struct.pack("<B4f", 1, 250.0, 0, 0, 0)) == SET_PTP_MOVJ_250
    assert _wire(10, 0) == GET_POSE


def test_reference_get_pose():
    assert request("GetPose").encode() == GET_POSE
    assert encode_frame(10, 0) == GET_POSE
    assert decode_frame(GET_POSE) == Frame(10, 0, b"")
    assert parse_request(decode_frame(GET_POSE)) == (COMMANDS["GetPose"], ())


def test_reference_set_ptp_movj():
    frame = request("SetPTPCmd", PtpMode.MOVJ_XYZ, 250, 0, 0, 0)
    assert frame == Frame(84, 0x03, SET_PTP_MOVJ_250[5:-1])
    assert frame.encode() == SET_PTP_MOVJ_250
    spec, values = parse_request(decode_frame(SET_PTP_MOVJ_250))
    assert spec.name == "SetPTPCmd"
    assert values == (1, 250.0, 0.0, 0.0, 0.0)


@pytest.mark.parametrize(
    ("name", "values", "queued", "hex_frame"),
    [
        # payload sum 0: pydobot's `% 255` checksum gets this wrong (01)
        ("GetDeviceSN", (), False, "AA AA 02 00 00 00"),
        # payload sum 1: the other value pydobot gets wrong
        ("GetDeviceName", (), False, "AA AA 02 01 00 FF"),
        # 110 + 3 + E8 + 03 = 0x15C -> 0x100 - 0x5C = 0xA4
        ("SetWAITCmd", (1000,), True, "AA AA 06 6E 03 E8 03 00 00 A4"),
        ("ClearAllAlarmsState", (), False, "AA AA 02 14 01 EB"),
        ("GetAlarmsState", (), False, "AA AA 02 14 00 EC"),
        ("SetEndEffectorGripper", (1, 1), True, "AA AA 04 3F 03 01 01 BC"),
        ("SetEndEffectorGripper", (1, 1), False, "AA AA 04 3F 01 01 01 BE"),
        ("SetQueuedCmdStartExec", (), False, "AA AA 02 F0 01 0F"),
        ("SetHOMECmd", (0,), True, "AA AA 06 1F 03 00 00 00 00 DE"),
    ],
)
def test_hand_computed_frames(name, values, queued, hex_frame):
    expected = bytes.fromhex(hex_frame)
    # the literal agrees with the definition written out here ...
    assert sum(expected[3:]) % 256 == 0
    assert expected[2] == len(expected) - 4
    # ... and with the encoder, and decodes back
    frame = request(name, *values, queued=queued)
    assert frame.encode() == expected
    assert decode_frame(expected) == frame
    spec, got = parse_request(decode_frame(expected))
    assert spec.name == name
    assert got == values


def test_hand_computed_struct_frames():
    params = struct.pack("<3f", 59.7, 0.0, 0.0)
    body = bytes([60, 0x03]) + params
    expected = b"\xaa\xaa" + bytes([2 + 12]) + body + bytes([(-sum(body)) % 256])
    assert request("SetEndEffectorParams", 59.7, 0.0, 0.0, queued=True).encode() == expected

    params = struct.pack("<8f", *([100.0] * 4 + [80.0] * 4))
    expected = _wire(80, 0x01, params)
    assert request("SetPTPJointParams", *([100.0] * 4 + [80.0] * 4)).encode() == expected


def test_pydobot_checksum_rejected():
    with pytest.raises(ProtocolError):
        decode_frame(bytes.fromhex("AA AA 02 00 00 01"))  # GetDeviceSN as pydobot sends it


@FAST
@given(st.integers(0, 255), st.integers(0, 255), st.binary(max_size=MAX_PARAMS))
def test_checksum_definition(cmd_id, ctrl, params):
    cs = checksum(cmd_id, ctrl, params)
    assert 0 <= cs <= 255
    assert (cmd_id + ctrl + sum(params) + cs) % 256 == 0
    assert encode_frame(cmd_id, ctrl, params) == _wire(cmd_id, ctrl, params)


def test_frame_properties():
    assert Frame(84, 0x03).rw and Frame(84, 0x03).queued
    assert Frame(30, 0x01).rw and not Frame(30, 0x01).queued
    assert not Frame(10, 0x00).rw and not Frame(10, 0x00).queued
    assert Frame(10, 0x00).encode() == GET_POSE


def test_largest_frame():
    params = bytes(range(MAX_PARAMS))
    wire = encode_frame(7, 0, params)
    assert MAX_PARAMS == 167 and MAX_LEN == 169
    assert wire[2] == MAX_LEN
    assert wire == _wire(7, 0, params)
    assert decode_frame(wire) == Frame(7, 0, params)


# ---------------------------------------------------------------------------------------------
# The command table
# ---------------------------------------------------------------------------------------------
# (id, rw, queue, request, reply), transcribed from the reference doc
EXPECTED_TABLE = {
    "GetDeviceSN": (0, False, "never", "", "str"),
    "SetDeviceSN": (0, True, "never", "str", ""),
    "GetDeviceName": (1, False, "never", "", "str"),
    "SetDeviceName": (1, True, "never", "str", ""),
    "GetDeviceVersion": (2, False, "never", "", "<BBB"),
    "GetPose": (10, False, "never", "", "<8f"),
    "ResetPose": (11, True, "never", "<Bff", ""),
    "GetAlarmsState": (20, False, "never", "", "bits"),
    "ClearAllAlarmsState": (20, True, "never", "", ""),
    "SetHOMEParams": (30, True, "optional", "<4f", ""),
    "SetHOMECmd": (31, True, "always", "<I", ""),
    "SetEndEffectorParams": (60, True, "optional", "<3f", ""),
    "SetEndEffectorSuctionCup": (62, True, "optional", "<BB", ""),
    "SetEndEffectorGripper": (63, True, "optional", "<BB", ""),
    "SetPTPJointParams": (80, True, "optional", "<8f", ""),
    "SetPTPCoordinateParams": (81, True, "optional", "<4f", ""),
    "SetPTPJumpParams": (82, True, "optional", "<2f", ""),
    "SetPTPCommonParams": (83, True, "optional", "<2f", ""),
    "SetPTPCmd": (84, True, "always", "<B4f", ""),
    "SetWAITCmd": (110, True, "always", "<I", ""),
    "SetQueuedCmdStartExec": (240, True, "never", "", ""),
    "SetQueuedCmdStopExec": (241, True, "never", "", ""),
    "SetQueuedCmdForceStopExec": (242, True, "never", "", ""),
    "SetQueuedCmdClear": (245, True, "never", "", ""),
    "GetQueuedCmdCurrentIndex": (246, False, "never", "", "<Q"),
    "GetQueuedCmdLeftSpace": (247, False, "never", "", "<I"),
    # the getters of the reference's settable parameters (same id, rw = 0)
    "GetHOMEParams": (30, False, "never", "", "<4f"),
    "GetEndEffectorParams": (60, False, "never", "", "<3f"),
    "GetEndEffectorSuctionCup": (62, False, "never", "", "<BB"),
    "GetEndEffectorGripper": (63, False, "never", "", "<BB"),
    "GetPTPJointParams": (80, False, "never", "", "<8f"),
    "GetPTPCoordinateParams": (81, False, "never", "", "<4f"),
    "GetPTPJumpParams": (82, False, "never", "", "<2f"),
    "GetPTPCommonParams": (83, False, "never", "", "<2f"),
    # CP and EIO, from the official SDK's ProtocolID.h / DobotType.h (not in the reference doc)
    "SetCPParams": (90, True, "optional", "<3fB", ""),
    "GetCPParams": (90, False, "never", "", "<3fB"),
    "SetCPCmd": (91, True, "always", "<B4f", ""),
    "SetCPLECmd": (92, True, "always", "<B4f", ""),
    "SetIOMultiplexing": (130, True, "optional", "<BB", ""),
    "GetIOMultiplexing": (130, False, "never", "<BB", "<BB"),
    "SetIODO": (131, True, "optional", "<BB", ""),
    "GetIODO": (131, False, "never", "<BB", "<BB"),
    "SetIOPWM": (132, True, "optional", "<Bff", ""),
    "GetIOPWM": (132, False, "never", "<Bff", "<Bff"),
    "GetIODI": (133, False, "never", "<BB", "<BB"),
    "GetIOADC": (134, False, "never", "<BH", "<BH"),
    "SetEMotor": (135, True, "optional", "<BBi", ""),
}


def test_command_table_matches_reference():
    assert set(COMMANDS) == set(EXPECTED_TABLE)
    for name, spec in COMMANDS.items():
        assert spec.name == name
        assert (spec.id, spec.rw, spec.queue, spec.request, spec.reply) == EXPECTED_TABLE[name]


def test_spec_for():
    assert spec_for(20, False).name == "GetAlarmsState"
    assert spec_for(20, True).name == "ClearAllAlarmsState"
    assert spec_for(84, 1).name == "SetPTPCmd"
    for cmd_id, rw in [(2, True), (10, True), (99, False), (255, True), (-1, False)]:
        with pytest.raises(ProtocolError):
            spec_for(cmd_id, rw)


# sensible parameters for every command; floats exactly representable as float32
SAMPLES = {
    "GetDeviceSN": (),
    "SetDeviceSN": ("DM1-2019-0042",),
    "GetDeviceName": (),
    "SetDeviceName": ("left arm",),
    "GetDeviceVersion": (),
    "GetPose": (),
    "ResetPose": (1, 45.0, -12.5),
    "GetAlarmsState": (),
    "ClearAllAlarmsState": (),
    "SetHOMEParams": (200.0, 0.0, 50.0, 0.0),
    "SetHOMECmd": (0,),
    "SetEndEffectorParams": (59.75, 0.0, 0.0),
    "SetEndEffectorSuctionCup": (1, 1),
    "SetEndEffectorGripper": (1, 0),
    "SetPTPJointParams": (200.0, 200.0, 200.0, 200.0, 150.0, 150.0, 150.0, 150.0),
    "SetPTPCoordinateParams": (200.0, 200.0, 150.0, 150.0),
    "SetPTPJumpParams": (20.0, 100.0),
    "SetPTPCommonParams": (50.0, 50.0),
    "SetPTPCmd": (PtpMode.MOVL_XYZ, 210.5, -35.25, 12.0, 90.0),
    "SetWAITCmd": (1500,),
    "SetQueuedCmdStartExec": (),
    "SetQueuedCmdStopExec": (),
    "SetQueuedCmdForceStopExec": (),
    "SetQueuedCmdClear": (),
    "GetQueuedCmdCurrentIndex": (),
    "GetQueuedCmdLeftSpace": (),
    "GetHOMEParams": (),
    "GetEndEffectorParams": (),
    "GetEndEffectorSuctionCup": (),
    "GetEndEffectorGripper": (),
    "GetPTPJointParams": (),
    "GetPTPCoordinateParams": (),
    "GetPTPJumpParams": (),
    "GetPTPCommonParams": (),
    "SetCPParams": (100.0, 50.0, 200.0, 1),
    "GetCPParams": (),
    "SetCPCmd": (1, 210.0, 10.0, 20.0, 50.0),
    "SetCPLECmd": (0, 5.0, 0.0, 0.0, 20.0),
    "SetIOMultiplexing": (2, 1),
    "GetIOMultiplexing": (2, 0),
    "SetIODO": (2, 1),
    "GetIODO": (2, 0),
    "SetIOPWM": (4, 1000.0, 50.0),
    "GetIOPWM": (4, 0.0, 0.0),
    "GetIODI": (3, 0),
    "GetIOADC": (5, 0),
    "SetEMotor": (0, 1, 10000),
}


def _queue_options(spec) -> list[bool]:
    return {"never": [False], "optional": [False, True], "always": [True]}[spec.queue]


def _expected_params(fmt: str, values: tuple) -> bytes:
    if fmt == "":
        return b""
    if fmt == "str":
        return values[0].encode("ascii") + b"\x00"
    return struct.pack(fmt, *values)


def test_samples_cover_every_command():
    assert set(SAMPLES) == set(COMMANDS)


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_round_trip_every_command(name):
    spec = COMMANDS[name]
    values = SAMPLES[name]
    for queued in _queue_options(spec):
        frame = request(name, *values, queued=queued)
        ctrl = (0x01 if spec.rw else 0) | (0x02 if queued else 0)
        assert (frame.id, frame.ctrl, frame.rw, frame.queued) == (spec.id, ctrl, spec.rw, queued)
        wire = frame.encode()
        assert wire == _wire(spec.id, ctrl, _expected_params(spec.request, values))
        decoded = decode_frame(wire)
        assert decoded == frame
        assert parse_request(decoded) == (spec, values)
        # and through the stream decoder, byte by byte
        out, dec = _feed(wire, range(len(wire)))
        assert out == [frame] and dec.pending == 0 and dec.dropped == 0


def test_always_queued_commands_are_queued_even_if_not_asked():
    assert request("SetPTPCmd", 1, 200.0, 0.0, 50.0, 0.0, queued=False).ctrl == 0x03
    assert request("SetWAITCmd", 10).queued
    assert request("SetHOMECmd", 0).queued


def test_set_home_cmd_accepts_sdk_and_dobotlink_forms():
    spec = COMMANDS["SetHOMECmd"]
    assert parse_request(decode_frame(_wire(31, 0x03, bytes(4)))) == (spec, (0,))
    assert parse_request(decode_frame(_wire(31, 0x03))) == (spec, (0,))


_FIELD = {
    "B": st.integers(0, 0xFF),
    "H": st.integers(0, 0xFFFF),
    "i": st.integers(-(2**31), 2**31 - 1),
    "I": st.integers(0, 0xFFFF_FFFF),
    "Q": st.integers(0, 2**64 - 1),
    "f": st.floats(width=32, allow_nan=False, allow_infinity=False),
}


def _values_st(fmt: str):
    if fmt == "":
        return st.just(())
    if fmt == "str":
        ascii_no_nul = st.characters(min_codepoint=1, max_codepoint=127)
        return st.tuples(st.text(alphabet=ascii_no_nul, max_size=MAX_PARAMS - 1))
    fields = []
    for count, code in re.findall(r"(\d*)([BHiIQf])", fmt):
        fields += [_FIELD[code]] * int(count or 1)
    return st.tuples(*fields)


@FAST
@given(st.data(), st.sampled_from(sorted(COMMANDS)))
def test_typed_round_trip(data, name):
    spec = COMMANDS[name]
    values = data.draw(_values_st(spec.request), label="values")
    queued = data.draw(st.sampled_from(_queue_options(spec)), label="queued")
    wire = request(name, *values, queued=queued).encode()
    assert wire == _wire(spec.id, wire[4], _expected_params(spec.request, values))
    assert parse_request(decode_frame(wire)) == (spec, values)


# ---------------------------------------------------------------------------------------------
# Replies
# ---------------------------------------------------------------------------------------------
QUEUEABLE = [s for s in COMMANDS.values() if s.queue != "never"]
BIG_INDICES = [0, 1, 2**32 - 1, 2**32, 2**32 + 7, 2**40 + 5, 2**64 - 1]


@pytest.mark.parametrize("spec", QUEUEABLE, ids=lambda s: s.name)
def test_queued_reply_carries_uint64_index(spec):
    ctrl = 0x01 | 0x02
    for index in BIG_INDICES:
        frame = reply(spec, True, index)
        wire = _wire(spec.id, ctrl, struct.pack("<Q", index))
        assert frame.encode() == wire
        assert len(frame.params) == 8
        assert parse_reply(spec, decode_frame(wire), True) == (index,)
        assert matches(spec, True, frame)
        assert not matches(spec, False, frame)


def test_queued_reply_hand_built_index_above_4_bytes():
    # SetPTPCmd reply with index 2**32 + 1: a 4-byte (pydobot 'L') reader would say 1
    wire = bytes.fromhex("AA AA 0A 54 03 01 00 00 00 01 00 00 00 A7")
    assert parse_reply(COMMANDS["SetPTPCmd"], decode_frame(wire), True) == (2**32 + 1,)


@pytest.mark.parametrize("params", [b"", b"\x01\x00\x00\x00", bytes(7), bytes(9), bytes(16)])
def test_queued_reply_wrong_index_size(params):
    with pytest.raises(ProtocolError):
        parse_reply(COMMANDS["SetPTPCmd"], Frame(84, 0x03, params), True)


@pytest.mark.parametrize("bad", [(-1,), (2**64,), (), (1, 2), (1.5,), ("7",)])
def test_queued_reply_bad_index(bad):
    with pytest.raises(ProtocolError):
        reply(COMMANDS["SetWAITCmd"], True, *bad)


def test_get_pose_reply():
    spec = COMMANDS["GetPose"]
    pose = (250.0, 0.0, 50.0, 0.0, 0.0, 30.5, 20.25, -10.0)
    wire = _wire(10, 0x00, struct.pack("<8f", *pose))
    assert wire[2] == 2 + 32 and len(wire) == 38
    assert reply(spec, False, *pose).encode() == wire
    assert parse_reply(spec, decode_frame(wire), False) == pose
    assert matches(spec, False, decode_frame(wire))
    # values that float32 rounds
    got = parse_reply(spec, reply(spec, False, 210.1, 0, 0, 0, 0, 0, 0, 0), False)
    assert got[0] == pytest.approx(210.1, abs=1e-4)
    for params in (bytes(28), bytes(36), b""):
        with pytest.raises(ProtocolError):
            parse_reply(spec, Frame(10, 0, params), False)
    with pytest.raises(ProtocolError):
        reply(spec, False, *pose[:7])
    with pytest.raises(ProtocolError):
        reply(spec, False, float("nan"), *pose[1:])


def test_other_typed_replies():
    version = COMMANDS["GetDeviceVersion"]
    assert parse_reply(version, Frame(2, 0, bytes([3, 1, 5])), False) == (3, 1, 5)
    assert reply(version, False, 3, 1, 5).encode() == _wire(2, 0, bytes([3, 1, 5]))
    left = COMMANDS["GetQueuedCmdLeftSpace"]
    assert parse_reply(left, Frame(247, 0, struct.pack("<I", 32)), False) == (32,)
    current = COMMANDS["GetQueuedCmdCurrentIndex"]
    frame = decode_frame(_wire(246, 0, struct.pack("<Q", 2**33 + 3)))
    assert parse_reply(current, frame, False) == (2**33 + 3,)
    with pytest.raises(ProtocolError):
        parse_reply(current, Frame(246, 0, struct.pack("<I", 3)), False)


def test_string_replies():
    sn = COMMANDS["GetDeviceSN"]
    assert reply(sn, False, "DM1-0042").encode() == _wire(0, 0, b"DM1-0042")
    assert parse_reply(sn, Frame(0, 0, b"DM1-0042"), False) == ("DM1-0042",)
    assert parse_reply(sn, Frame(0, 0, b"DM1-0042\x00\xff junk"), False) == ("DM1-0042",)
    assert parse_reply(sn, Frame(0, 0, b""), False) == ("",)
    # non-ASCII from the device is replaced, never raised
    (name,) = parse_reply(COMMANDS["GetDeviceName"], Frame(1, 0, b"arm\xe9"), False)
    assert name.startswith("arm") and len(name) == 4


def test_setter_replies_have_no_params():
    spec = COMMANDS["SetHOMEParams"]
    frame = reply(spec, False)
    assert frame.encode() == _wire(30, 0x01)
    assert parse_reply(spec, frame, False) == ()
    with pytest.raises(ProtocolError):
        reply(spec, False, 1.0)


def test_reply_id_must_match():
    with pytest.raises(ProtocolError):
        parse_reply(COMMANDS["GetPose"], Frame(11, 0, bytes(32)), False)
    with pytest.raises(ProtocolError):
        parse_reply(COMMANDS["SetPTPCmd"], Frame(110, 3, bytes(8)), True)


def test_matches():
    get_alarms, clear = COMMANDS["GetAlarmsState"], COMMANDS["ClearAllAlarmsState"]
    assert matches(get_alarms, False, Frame(20, 0x00, bytes(16)))
    assert not matches(get_alarms, False, Frame(20, 0x01))
    assert matches(clear, False, Frame(20, 0x01))
    assert not matches(clear, False, Frame(20, 0x00, bytes(16)))
    ptp = COMMANDS["SetPTPCmd"]
    assert matches(ptp, True, Frame(84, 0x03, bytes(8)))
    assert not matches(ptp, True, Frame(83, 0x03, bytes(8)))
    assert not matches(ptp, True, Frame(84, 0x01))


@FAST
@given(
    st.sampled_from(sorted(COMMANDS)),
    st.booleans(),
    st.lists(
        st.one_of(
            st.integers(-(2**70), 2**70),
            st.floats(),
            st.text(max_size=8),
            st.binary(max_size=8),
            st.none(),
        ),
        max_size=9,
    ),
)
def test_builders_raise_only_protocol_error(name, queued, values):
    spec = COMMANDS[name]
    try:
        frame = request(name, *values, queued=queued)
    except ProtocolError:
        pass
    else:
        assert parse_request(decode_frame(frame.encode()))[0] == spec
    try:
        frame = reply(spec, queued, *values)
        wire = frame.encode()
    except ProtocolError:
        pass
    else:
        parse_reply(spec, decode_frame(wire), queued)


# ---------------------------------------------------------------------------------------------
# Alarms
# ---------------------------------------------------------------------------------------------
def test_alarm_code_is_8_times_byte_plus_bit():
    bits = bytearray(16)
    bits[2] = 0b0000_0010  # byte 2, bit 1 -> 0x11
    assert decode_alarms(bytes(bits)) == [Alarm(0x11, "planning: no inverse-kinematics solution")]
    bits[0] |= 0x01  # 0x00 reset
    bits[8] |= 0x02  # 0x41 J1 negative limit
    bits[13] |= 0x08  # 0x6B J4 following error
    got = decode_alarms(bytes(bits))
    assert [a.code for a in got] == [0x00, 0x11, 0x41, 0x6B]
    assert [a.name for a in got] == [
        "reset",
        "planning: no inverse-kinematics solution",
        "J1 negative limit",
        "J4 following error",
    ]


def test_alarm_bitfields_of_other_lengths():
    assert decode_alarms(b"") == []
    assert decode_alarms(bytes(16)) == []
    assert decode_alarms(b"\x80") == [Alarm(7, "unknown alarm")]
    bits = bytearray(20)
    bits[19] = 0x80
    assert decode_alarms(bytes(bits)) == [Alarm(159, "unknown alarm")]
    bits = bytearray(10)
    bits[9] = 0x03
    assert decode_alarms(bytes(bits)) == [
        Alarm(0x48, "parallelogram positive limit"),
        Alarm(0x49, "parallelogram negative limit"),
    ]


@pytest.mark.parametrize("size", [0, 1, 13, 16, 17, 32, MAX_PARAMS])
def test_alarm_reply_any_length(size):
    spec = COMMANDS["GetAlarmsState"]
    bits = bytearray(size)
    if size > 2:
        bits[2] = 0x02
    wire = _wire(20, 0x00, bytes(bits))
    assert reply(spec, False, bytes(bits)).encode() == wire
    (got,) = parse_reply(spec, decode_frame(wire), False)
    assert got == bytes(bits)
    assert [a.code for a in decode_alarms(got)] == ([0x11] if size > 2 else [])


def test_alarm_reply_too_long_for_a_frame():
    with pytest.raises(ProtocolError):
        reply(COMMANDS["GetAlarmsState"], False, bytes(MAX_PARAMS + 1)).encode()


def test_encode_alarms():
    assert encode_alarms([]) == bytes(16)
    assert encode_alarms({0x11}) == bytes([0, 0, 0x02]) + bytes(13)
    assert encode_alarms({0x11}, size=3) == bytes([0, 0, 0x02])
    assert encode_alarms([130]) == bytes(16) + b"\x04"
    with pytest.raises(ProtocolError):
        encode_alarms([3, -1])


@FAST
@given(st.sets(st.integers(0, 300), max_size=20), st.integers(0, 40))
def test_alarm_round_trip(codes, size):
    bits = encode_alarms(codes, size=size)
    assert len(bits) == max([size] + [c // 8 + 1 for c in codes])
    assert [a.code for a in decode_alarms(bits)] == sorted(codes)
    for c in codes:
        assert bits[c // 8] >> (c % 8) & 1


def test_alarm_names_match_reference():
    expected = (
        set(range(0x00, 0x05))
        | set(range(0x10, 0x16))
        | set(range(0x20, 0x23))
        | set(range(0x30, 0x34))
        | set(range(0x40, 0x4A))
        | set(range(0x50, 0x54))
        | set(range(0x60, 0x6C))
    )
    assert set(ALARM_NAMES) == expected
    assert ALARM_NAMES[0x11] == "planning: no inverse-kinematics solution"
    assert ALARM_NAMES[0x21] == "motion: no inverse-kinematics solution"
    assert ALARM_NAMES[0x33] == "J4 overspeed"
    assert ALARM_NAMES[0x40] == "J1 positive limit"
    assert ALARM_NAMES[0x47] == "J4 negative limit"
    assert ALARM_NAMES[0x52] == "J3 lost steps"
    assert alarm(0x11) == Alarm(0x11, "planning: no inverse-kinematics solution")
    assert str(alarm(0x11)) == "0x11 planning: no inverse-kinematics solution"
    assert alarm(0x99) == Alarm(0x99, "unknown alarm")


# ---------------------------------------------------------------------------------------------
# Malformed input: ProtocolError and nothing else
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"\xaa",
        GET_POSE[:5],  # too short
        b"\xaa\xab\x02\x0a\x00\xf6",  # bad header
        b"\x55\xaa\x02\x0a\x00\xf6",
        b"\xaa\xaa\x00\x0a\x00\xf6",  # length 0 / 1 implausible
        b"\xaa\xaa\x01\x0a\x00\xf6",
        _wire(1, 0, bytes(168)),  # length 170 > MAX_LEN, checksum fine
        b"\xaa\xaa\xff" + bytes(252) + b"\x00",  # length 255
        GET_POSE + b"\x00",  # longer than the length byte says
        b"\xaa\xaa\x03\x0a\x00\xf6",  # shorter than the length byte says
        SET_PTP_MOVJ_250[:-1],
        GET_POSE[:-1] + b"\xf7",  # bad checksum
        SET_PTP_MOVJ_250[:9] + b"\x44" + SET_PTP_MOVJ_250[10:],
        bytes.fromhex("AA AA 02 00 00 01"),
    ],
)
def test_decode_frame_errors(data):
    with pytest.raises(ProtocolError):
        decode_frame(data)


@st.composite
def _near_frames(draw):
    wire = bytearray(_wire_of(draw(frames_st)))
    how = draw(st.sampled_from(["byte", "cut", "extend", "length"]))
    if how == "byte":
        i = draw(st.integers(0, len(wire) - 1))
        wire[i] = draw(st.integers(0, 255))
    elif how == "cut":
        del wire[draw(st.integers(0, len(wire) - 1)) :]
    elif how == "extend":
        wire += draw(st.binary(min_size=1, max_size=4))
    else:
        wire[2] = draw(st.integers(0, 255))
    return bytes(wire)


@FAST
@given(st.one_of(st.binary(max_size=40), _near_frames()))
def test_decode_frame_total(data):
    try:
        frame = decode_frame(data)
    except ProtocolError:
        return
    assert _wire_of(frame) == data
    assert frame.encode() == data


@pytest.mark.parametrize(
    ("cmd_id", "ctrl", "params"),
    [(-1, 0, b""), (256, 0, b""), (0, -1, b""), (0, 256, b""), (1, 0, bytes(MAX_PARAMS + 1))],
)
def test_encode_frame_errors(cmd_id, ctrl, params):
    with pytest.raises(ProtocolError):
        encode_frame(cmd_id, ctrl, params)


def _np_float32_nan():
    np = pytest.importorskip("numpy")
    return np.float32("nan")


@pytest.mark.parametrize(
    ("name", "values", "queued"),
    [
        ("GetFoo", (), False),  # unknown command
        ("getpose", (), False),
        ("SetPTPCmd", (1, float("nan"), 0.0, 0.0, 0.0), False),  # not finite
        ("SetPTPCmd", (1, 0.0, float("inf"), 0.0, 0.0), False),
        ("SetHOMEParams", (0.0, 0.0, 0.0, float("-inf")), True),
        ("SetPTPCmd", (1, 1e39, 0.0, 0.0, 0.0), False),  # beyond float32
        ("SetPTPCommonParams", (-1e300, 50.0), False),
        ("SetPTPCmd", (1, 200.0, 0.0, 0.0), False),  # too few / too many
        ("SetPTPCmd", (1, 200.0, 0.0, 0.0, 0.0, 0.0), False),
        ("GetPose", (1,), False),
        ("SetDeviceSN", (), False),
        ("SetDeviceSN", ("a", "b"), False),
        ("SetPTPCmd", (1, "200", 0.0, 0.0, 0.0), False),  # wrong type
        ("SetPTPCmd", (1.5, 200.0, 0.0, 0.0, 0.0), False),
        ("SetPTPCmd", (None, 200.0, 0.0, 0.0, 0.0), False),
        ("SetWAITCmd", (-1,), True),  # out of range
        ("SetWAITCmd", (2**32,), True),
        ("SetEndEffectorGripper", (256, 0), True),
        ("SetDeviceName", ("x" * MAX_PARAMS,), False),  # string (plus NUL) too long
        ("SetDeviceName", ("arm é",), False),  # not ASCII
        ("SetDeviceName", ("ab\x00cd",), False),  # NUL would truncate it on the device
        ("GetPose", (), True),  # queued for a never-queued command
        ("ClearAllAlarmsState", (), True),
        ("SetQueuedCmdStartExec", (), True),
        ("SetDeviceSN", ("x",), True),
        ("GetQueuedCmdCurrentIndex", (), True),
    ],
)
def test_request_errors(name, values, queued):
    with pytest.raises(ProtocolError):
        request(name, *values, queued=queued)


def test_request_string_limits():
    longest = "x" * (MAX_PARAMS - 1)
    wire = request("SetDeviceName", longest).encode()
    assert wire == _wire(1, 0x01, longest.encode() + b"\x00")
    assert wire[2] == MAX_LEN
    assert parse_request(decode_frame(wire))[1] == (longest,)


def test_request_numpy_nan():
    nan = _np_float32_nan()
    with pytest.raises(ProtocolError):
        request("SetPTPCmd", 1, nan, 0.0, 0.0, 0.0)
    np = pytest.importorskip("numpy")
    frame = request("SetPTPCmd", 1, np.float32(200.5), np.float64(-3.25), np.int64(7), 0.0)
    assert parse_request(frame)[1] == (1, 200.5, -3.25, 7.0, 0.0)


@pytest.mark.parametrize(
    "frame",
    [
        Frame(99, 0x00),  # unknown id
        Frame(2, 0x01),  # known id, unknown rw
        Frame(247, 0x01),
        Frame(10, 0x02),  # queued, never-queued command
        Frame(240, 0x03),
        Frame(84, 0x03, b"\x01" + bytes(15)),  # wrong parameter length
        Frame(84, 0x03, b"\x01" + bytes(17)),
        Frame(31, 0x03, bytes(2)),
        Frame(110, 0x03, bytes(8)),
        Frame(11, 0x01, bytes(8)),
    ],
)
def test_parse_request_errors(frame):
    with pytest.raises(ProtocolError):
        parse_request(frame)


@pytest.mark.parametrize(
    ("name", "values"),
    [
        ("GetDeviceSN", ()),  # string reply without the string
        ("GetDeviceSN", ("a", "b")),
        ("GetAlarmsState", ()),  # bitfield reply without the bitfield
        ("GetAlarmsState", (b"\x01", b"\x02")),
        ("GetAlarmsState", (5,)),  # an int is not a bitfield
        ("GetDeviceVersion", (1, 2)),
        ("GetDeviceVersion", (1, 2, 300)),
        ("GetQueuedCmdLeftSpace", (-1,)),
    ],
)
def test_reply_errors(name, values):
    with pytest.raises(ProtocolError):
        reply(COMMANDS[name], False, *values)


# ---------------------------------------------------------------------------------------------
# StreamDecoder: deterministic cases
# ---------------------------------------------------------------------------------------------
def test_stream_empty_and_trailing_header_byte():
    dec = StreamDecoder()
    assert dec.feed(b"") == []
    assert dec.feed(b"\x01\x02\xaa") == []
    assert (dec.pending, dec.dropped) == (1, 2)  # the AA may start a header
    assert dec.feed(GET_POSE[1:]) == [Frame(10, 0)]
    assert (dec.pending, dec.dropped) == (0, 2)


def test_stream_byte_by_byte():
    wires = [GET_POSE, SET_PTP_MOVJ_250, _wire(20, 0, bytes(16)), _wire(7, 0, bytes(MAX_PARAMS))]
    stream = b"".join(wires)
    out, dec = _feed(stream, range(len(stream)))
    assert out == [decode_frame(w) for w in wires]
    assert dec.pending == 0 and dec.dropped == 0


def test_stream_reset_drops_partial_frame():
    dec = StreamDecoder()
    assert dec.feed(SET_PTP_MOVJ_250[:10]) == []
    assert dec.pending == 10
    dec.reset()
    assert (dec.pending, dec.dropped) == (0, 10)
    assert dec.feed(SET_PTP_MOVJ_250[10:]) == []  # the rest of the lost datagram is garbage
    assert dec.feed(GET_POSE) == [Frame(10, 0)]


def test_stream_skips_pydobot_checksum_and_implausible_length():
    bad_sn = bytes.fromhex("AA AA 02 00 00 01")
    stream = bad_sn + b"\xaa" + GET_POSE + b"\xaa\xaa\xaa" + SET_PTP_MOVJ_250
    out, _ = _feed(stream)
    assert out == [Frame(10, 0), decode_frame(SET_PTP_MOVJ_250)]


def test_stream_rejects_implausible_lengths():
    too_long = _wire(1, 0, bytes(MAX_PARAMS + 1))  # length byte 170, checksum fine
    out, dec = _feed(too_long + GET_POSE)
    assert out == [Frame(10, 0)]
    assert dec.dropped == len(too_long)
    for head in (b"\xaa\xaa\xf0", b"\xaa\xaa\xff", b"\xaa\xaa\x00", b"\xaa\xaa\x01"):
        dec = StreamDecoder()
        assert dec.feed(head + bytes(10)) == []
        assert dec.pending == 0  # nothing plausible to wait for


def test_stream_truncated_long_frame_then_frame_without_more_bytes():
    # a frame claiming 169 bytes is cut after 9: the next frame must come out now, not after
    # 160 more bytes that may never arrive
    truncated = _wire(7, 0, bytes(MAX_PARAMS))[:9]
    dec = StreamDecoder()
    assert dec.feed(truncated + GET_POSE) == [Frame(10, 0)]
    assert (dec.pending, dec.dropped) == (0, 9)
    # same, in two pieces
    dec = StreamDecoder()
    assert dec.feed(truncated) == []
    assert dec.feed(GET_POSE) == [Frame(10, 0)]
    assert dec.pending == 0


def test_stream_complete_frame_wins_over_frame_inside_it():
    inner = _wire(5, 0, b"\x01\x02")
    outer = _wire(9, 0, b"\x10" + inner + b"\x20")
    assert decode_frame(inner) and _has_embedded_frame(outer)
    out, _ = _feed(outer + GET_POSE)
    assert out == [decode_frame(outer), Frame(10, 0)]


def test_stream_truncation_ambiguity_is_resolved_for_truncation():
    """``outer`` cut just after the frame inside it is byte for byte "truncated frame + valid
    frame"; the decoder must deliver that frame at once (it cannot wait for bytes that may never
    come), so a frame containing a complete frame can be lost when split there. This is why the
    chunking properties exclude such frames."""
    inner = _wire(5, 0, b"\x01\x02")
    outer = _wire(9, 0, b"\x10" + inner + b"\x20")
    cut = 6 + len(inner)
    assert outer[:cut] == outer[:6] + inner
    dec = StreamDecoder()
    assert dec.feed(outer[:cut]) == [decode_frame(inner)]


def test_stream_unavoidable_case_garbage_forming_a_valid_frame():
    """Garbage ``AA AA 06 A0 00`` plus the first 5 bytes of GetPose is a valid frame on the wire
    (A0 + 00 + AA + AA + 02 + 0A + 00 = 0x200), so GetPose's own header is consumed by it. The
    properties below exclude exactly this with ``_spans_out_of``."""
    junk = bytes.fromhex("AA AA 06 A0 00")
    stream = junk + GET_POSE
    assert _spans_out_of(stream, 0, len(junk))
    out, _ = _feed(stream)
    assert out == [Frame(0xA0, 0x00, GET_POSE[:4])]  # GET_POSE[4] is its checksum
    # one more frame after it is recovered
    out, _ = _feed(stream + SET_PTP_MOVJ_250)
    assert out[-1] == decode_frame(SET_PTP_MOVJ_250)


# ---------------------------------------------------------------------------------------------
# StreamDecoder: properties
# ---------------------------------------------------------------------------------------------
@FUZZ
@given(st.data(), st.one_of(st.binary(max_size=400), st.lists(_byte, max_size=400).map(bytes)))
def test_fuzz_random_bytes(data, stream):
    out, _ = _feed(stream, _cuts(data, len(stream)))
    pos = 0
    for frame in out:
        assert isinstance(frame, Frame)
        wire = _wire_of(frame)
        assert 2 <= wire[2] <= 169
        assert sum(wire[3:]) % 256 == 0
        # every frame is there on the wire, in order, without overlapping the one before
        at = stream.find(wire, pos)
        assert at >= 0
        pos = at + len(wire)


@FUZZ
@given(st.data(), st.lists(frames_st, min_size=1, max_size=6))
def test_fuzz_chunked_valid_frames(data, frames):
    wires = [_wire_of(f) for f in frames]
    assume(not any(_has_embedded_frame(w) for w in wires))
    stream = b"".join(wires)
    out, dec = _feed(stream, _cuts(data, len(stream)))
    assert out == frames
    assert dec.pending == 0 and dec.dropped == 0


def _check_recovered(data, junk: bytes, frames: list[Frame], chunked: bool) -> list[Frame]:
    wires = [_wire_of(f) for f in frames]
    stream = junk + b"".join(wires)
    assume(not _spans_out_of(stream, 0, len(junk)))
    cuts = ()
    if chunked:
        assume(not any(_has_embedded_frame(w) for w in wires))
        cuts = _cuts(data, len(stream))
    out, dec = _feed(stream, cuts)
    assert out[-len(frames) :] == frames
    assert len(out) >= len(frames)
    assert dec.pending == 0  # nothing is waiting for bytes that will never come
    return out


@FUZZ
@given(st.data(), garbage_st, st.lists(frames_st, min_size=1, max_size=4), st.booleans())
def test_fuzz_garbage_then_frames(data, junk, frames, chunked):
    _check_recovered(data, junk, frames, chunked)


@FUZZ
@given(st.data(), frames_st, st.lists(frames_st, min_size=1, max_size=3), st.booleans())
def test_fuzz_truncated_frame_then_frames(data, victim, frames, chunked):
    wire = _wire_of(victim)
    cut = data.draw(st.integers(1, len(wire) - 1), label="cut")
    _check_recovered(data, wire[:cut], frames, chunked)


@FUZZ
@given(st.data(), frames_st, st.lists(frames_st, min_size=1, max_size=3), st.booleans())
def test_fuzz_bit_flip_then_frames(data, victim, frames, chunked):
    wire = bytearray(_wire_of(victim))
    bit = data.draw(st.integers(0, 8 * len(wire) - 1), label="bit")
    wire[bit // 8] ^= 1 << (bit % 8)
    with pytest.raises(ProtocolError):
        decode_frame(bytes(wire))
    _check_recovered(data, bytes(wire), frames, chunked)


@FUZZ
@given(st.data(), st.lists(st.tuples(garbage_st, frames_st), min_size=1, max_size=4))
def test_fuzz_interleaved_garbage(data, pairs):
    stream = b""
    junk_spans = []
    for junk, frame in pairs:
        junk_spans.append((len(stream), len(stream) + len(junk)))
        stream += junk + _wire_of(frame)
    frames = [f for _, f in pairs]
    for start, stop in junk_spans:
        assume(not _spans_out_of(stream, start, stop))
    assume(not any(_has_embedded_frame(_wire_of(f)) for f in frames))
    out, dec = _feed(stream, _cuts(data, len(stream)))
    assert _is_subsequence(frames, out)
    assert out[-1] == frames[-1]
    assert dec.pending == 0
    if all(0xAA not in junk for junk, _ in pairs):
        # garbage without a header byte cannot produce frames: exactly the real ones come out
        assert out == frames
        assert dec.dropped == sum(len(junk) for junk, _ in pairs)
