"""The Dobot Magician wire protocol: framing, checksum, the command table, typed requests and
reply decoding, and a stream decoder that resynchronises on garbage.

Frame layout (``shared/reference/dobot-magician.md``)::

    AA AA | len | id | ctrl | params... | checksum

``len`` = 2 + number of parameter bytes; ``ctrl`` bit 0 = rw (1 = set/write), bit 1 = queued;
checksum = ``(-(id + ctrl + sum(params))) & 0xFF`` so that id + ctrl + params + checksum is 0 mod
256 (pydobot's ``% 255`` is wrong and not copied). Parameters are little-endian, packed.

The command table (``COMMANDS``) holds the reference's rows, the getters of its settable
parameters (same id, rw = 0) and, from the official SDK, the CP and EIO commands.

Nothing here does I/O. Every malformed input raises ``hal.errors.ProtocolError`` and nothing else.
"""

from __future__ import annotations

import math
import numbers
import struct
from dataclasses import dataclass
from enum import IntEnum

from hal.arm import Alarm
from hal.errors import ProtocolError

HEADER = b"\xaa\xaa"
MAX_LEN = 169  #: largest ``len`` field accepted (id + ctrl + params), from the SDK's ProtocolDef.h
MAX_PARAMS = MAX_LEN - 2

CTRL_RW = 0x01
CTRL_QUEUED = 0x02


class PtpMode(IntEnum):
    """SetPTPCmd modes."""

    JUMP_XYZ = 0
    MOVJ_XYZ = 1
    MOVL_XYZ = 2
    JUMP_ANGLE = 3
    MOVJ_ANGLE = 4
    MOVL_ANGLE = 5
    MOVJ_ANGLE_INC = 6
    MOVL_XYZ_INC = 7
    MOVJ_XYZ_INC = 8
    JUMP_MOVL_XYZ = 9


CARTESIAN_MODES = {PtpMode.JUMP_XYZ, PtpMode.MOVJ_XYZ, PtpMode.MOVL_XYZ, PtpMode.JUMP_MOVL_XYZ}
JOINT_MODES = {PtpMode.JUMP_ANGLE, PtpMode.MOVJ_ANGLE, PtpMode.MOVL_ANGLE}
INCREMENTAL_MODES = {PtpMode.MOVJ_ANGLE_INC, PtpMode.MOVL_XYZ_INC, PtpMode.MOVJ_XYZ_INC}


# ---------------------------------------------------------------------------------------------
# Frames
# ---------------------------------------------------------------------------------------------
def checksum(cmd_id: int, ctrl: int, params: bytes) -> int:
    """The byte that makes ``id + ctrl + sum(params) + checksum`` a multiple of 256."""
    return (-(cmd_id + ctrl + sum(params))) & 0xFF


@dataclass(frozen=True)
class Frame:
    """One protocol frame, request or reply."""

    id: int
    ctrl: int
    params: bytes = b""

    @property
    def rw(self) -> bool:
        return bool(self.ctrl & CTRL_RW)

    @property
    def queued(self) -> bool:
        return bool(self.ctrl & CTRL_QUEUED)

    def encode(self) -> bytes:
        return encode_frame(self.id, self.ctrl, self.params)


def encode_frame(cmd_id: int, ctrl: int, params: bytes = b"") -> bytes:
    """Bytes of one frame. Raises ``ProtocolError`` for an out-of-range id/ctrl or long params."""
    if not 0 <= cmd_id <= 0xFF or not 0 <= ctrl <= 0xFF:
        raise ProtocolError(f"id {cmd_id} / ctrl {ctrl} out of byte range")
    if len(params) > MAX_PARAMS:
        raise ProtocolError(f"{len(params)} parameter bytes exceed the maximum of {MAX_PARAMS}")
    body = bytes((cmd_id, ctrl)) + bytes(params)
    return HEADER + bytes((len(body),)) + body + bytes((checksum(cmd_id, ctrl, params),))


def decode_frame(data: bytes) -> Frame:
    """Decode exactly one complete frame; anything else raises ``ProtocolError``."""
    data = bytes(data)
    if len(data) < 6:
        raise ProtocolError(f"frame too short ({len(data)} bytes)")
    if data[:2] != HEADER:
        raise ProtocolError(f"bad header {data[:2].hex(' ')}")
    length = data[2]
    if not 2 <= length <= MAX_LEN:
        raise ProtocolError(f"implausible length byte {length}")
    if len(data) != length + 4:
        raise ProtocolError(f"length byte says {length + 4} bytes, got {len(data)}")
    cmd_id, ctrl, params, cs = data[3], data[4], data[5:-1], data[-1]
    if checksum(cmd_id, ctrl, params) != cs:
        raise ProtocolError(f"bad checksum {cs:#04x} for id {cmd_id}")
    return Frame(cmd_id, ctrl, params)


class StreamDecoder:
    """Turns a byte stream with garbage, truncated and corrupted frames into valid frames.

    Like the official receiver it drops bytes until ``AA AA``, a plausible length and a valid
    checksum line up. In addition, when a candidate frame is still incomplete but a complete valid
    frame starts later in the buffer, the candidate is taken for garbage (a truncated frame) and
    the later frame is returned at once instead of waiting for bytes that may never come.
    ``dropped`` counts the bytes thrown away.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.dropped = 0

    def reset(self) -> None:
        """Forget any partial frame (used between UDP datagrams)."""
        self.dropped += len(self._buf)
        self._buf.clear()

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a frame."""
        return len(self._buf)

    def feed(self, data: bytes) -> list[Frame]:
        """Add bytes; return every frame completed by them, in order."""
        self._buf += data
        out: list[Frame] = []
        buf = self._buf
        pos = 0
        while True:
            start = buf.find(HEADER, pos)
            if start < 0:
                # keep a trailing 0xAA: it may be the first half of a header
                keep = len(buf) - 1 if buf and buf[-1] == 0xAA else len(buf)
                self.dropped += keep
                del buf[:keep]
                return out
            status, frame, end = self._try(buf, start)
            if status == "ok":
                self.dropped += start
                out.append(frame)
                del buf[:end]
                pos = 0
            elif status == "bad":
                pos = start + 1
            else:  # incomplete: is there a complete valid frame further on?
                nxt = self._next_complete(buf, start + 1)
                if nxt is None:
                    self.dropped += start
                    del buf[:start]
                    return out
                pos = nxt

    @staticmethod
    def _try(buf: bytearray, start: int) -> tuple[str, Frame | None, int]:
        if len(buf) < start + 3:
            return "incomplete", None, 0
        length = buf[start + 2]
        if not 2 <= length <= MAX_LEN:
            return "bad", None, 0
        end = start + length + 4
        if len(buf) < end:
            return "incomplete", None, 0
        cmd_id, ctrl = buf[start + 3], buf[start + 4]
        params = bytes(buf[start + 5 : end - 1])
        if checksum(cmd_id, ctrl, params) != buf[end - 1]:
            return "bad", None, 0
        return "ok", Frame(cmd_id, ctrl, params), end

    @classmethod
    def _next_complete(cls, buf: bytearray, pos: int) -> int | None:
        while True:
            start = buf.find(HEADER, pos)
            if start < 0:
                return None
            if cls._try(buf, start)[0] == "ok":
                return start
            pos = start + 1


# ---------------------------------------------------------------------------------------------
# The command table
# ---------------------------------------------------------------------------------------------
NEVER, OPTIONAL, ALWAYS = "never", "optional", "always"


@dataclass(frozen=True)
class CommandSpec:
    """One row of the protocol's command table.

    ``request``/``reply`` are ``struct`` formats, ``"str"`` (ASCII, NUL-terminated on request),
    ``"bits"`` (alarm bitfield of any length) or ``""`` (no parameters). A queued command's reply
    is always the queue index ``<Q``. ``queue`` says how ``request`` builds the frame
    (``always``: queued even if not asked); a device may still receive an ``always`` command
    unqueued from another client (magician_ros2 sends SetPTPCmd/SetHOMECmd that way), and
    ``parse_request`` accepts it.
    """

    name: str
    id: int
    rw: bool
    queue: str
    request: str = ""
    reply: str = ""


COMMANDS: dict[str, CommandSpec] = {
    c.name: c
    for c in (
        CommandSpec("GetDeviceSN", 0, False, NEVER, "", "str"),
        CommandSpec("SetDeviceSN", 0, True, NEVER, "str", ""),
        CommandSpec("GetDeviceName", 1, False, NEVER, "", "str"),
        CommandSpec("SetDeviceName", 1, True, NEVER, "str", ""),
        CommandSpec("GetDeviceVersion", 2, False, NEVER, "", "<BBB"),
        CommandSpec("GetPose", 10, False, NEVER, "", "<8f"),
        CommandSpec("ResetPose", 11, True, NEVER, "<Bff", ""),
        CommandSpec("GetAlarmsState", 20, False, NEVER, "", "bits"),
        CommandSpec("ClearAllAlarmsState", 20, True, NEVER, "", ""),
        CommandSpec("SetHOMEParams", 30, True, OPTIONAL, "<4f", ""),
        CommandSpec("GetHOMEParams", 30, False, NEVER, "", "<4f"),
        CommandSpec("SetHOMECmd", 31, True, ALWAYS, "<I", ""),
        CommandSpec("SetEndEffectorParams", 60, True, OPTIONAL, "<3f", ""),
        CommandSpec("GetEndEffectorParams", 60, False, NEVER, "", "<3f"),
        CommandSpec("SetEndEffectorSuctionCup", 62, True, OPTIONAL, "<BB", ""),
        CommandSpec("GetEndEffectorSuctionCup", 62, False, NEVER, "", "<BB"),
        CommandSpec("SetEndEffectorGripper", 63, True, OPTIONAL, "<BB", ""),
        CommandSpec("GetEndEffectorGripper", 63, False, NEVER, "", "<BB"),
        CommandSpec("SetPTPJointParams", 80, True, OPTIONAL, "<8f", ""),
        CommandSpec("GetPTPJointParams", 80, False, NEVER, "", "<8f"),
        CommandSpec("SetPTPCoordinateParams", 81, True, OPTIONAL, "<4f", ""),
        CommandSpec("GetPTPCoordinateParams", 81, False, NEVER, "", "<4f"),
        CommandSpec("SetPTPJumpParams", 82, True, OPTIONAL, "<2f", ""),
        CommandSpec("GetPTPJumpParams", 82, False, NEVER, "", "<2f"),
        CommandSpec("SetPTPCommonParams", 83, True, OPTIONAL, "<2f", ""),
        CommandSpec("GetPTPCommonParams", 83, False, NEVER, "", "<2f"),
        CommandSpec("SetPTPCmd", 84, True, ALWAYS, "<B4f", ""),
        # CP (continuous path) and EIO: ids and packed structs from the official SDK
        # (DobotDll's ProtocolID.h / DobotType.h: CPParams, CPCmd, IOMultiplexing, IODO, IOPWM,
        # IODI, IOADC, EMotor); the IO getters send the struct with the address filled in
        CommandSpec("SetCPParams", 90, True, OPTIONAL, "<3fB", ""),
        CommandSpec("GetCPParams", 90, False, NEVER, "", "<3fB"),
        CommandSpec("SetCPCmd", 91, True, ALWAYS, "<B4f", ""),
        CommandSpec("SetCPLECmd", 92, True, ALWAYS, "<B4f", ""),
        CommandSpec("SetWAITCmd", 110, True, ALWAYS, "<I", ""),
        CommandSpec("SetIOMultiplexing", 130, True, OPTIONAL, "<BB", ""),
        CommandSpec("GetIOMultiplexing", 130, False, NEVER, "<BB", "<BB"),
        CommandSpec("SetIODO", 131, True, OPTIONAL, "<BB", ""),
        CommandSpec("GetIODO", 131, False, NEVER, "<BB", "<BB"),
        CommandSpec("SetIOPWM", 132, True, OPTIONAL, "<Bff", ""),
        CommandSpec("GetIOPWM", 132, False, NEVER, "<Bff", "<Bff"),
        CommandSpec("GetIODI", 133, False, NEVER, "<BB", "<BB"),
        CommandSpec("GetIOADC", 134, False, NEVER, "<BH", "<BH"),
        CommandSpec("SetEMotor", 135, True, OPTIONAL, "<BBi", ""),
        CommandSpec("SetQueuedCmdStartExec", 240, True, NEVER),
        CommandSpec("SetQueuedCmdStopExec", 241, True, NEVER),
        CommandSpec("SetQueuedCmdForceStopExec", 242, True, NEVER),
        CommandSpec("SetQueuedCmdClear", 245, True, NEVER),
        CommandSpec("GetQueuedCmdCurrentIndex", 246, False, NEVER, "", "<Q"),
        CommandSpec("GetQueuedCmdLeftSpace", 247, False, NEVER, "", "<I"),
    )
}

_BY_ID_RW: dict[tuple[int, bool], CommandSpec] = {(c.id, c.rw): c for c in COMMANDS.values()}


def spec_for(cmd_id: int, rw: bool) -> CommandSpec:
    """The table row for an id and rw bit; ``ProtocolError`` for an unknown command."""
    try:
        return _BY_ID_RW[(cmd_id, bool(rw))]
    except KeyError:
        raise ProtocolError(f"unknown command id {cmd_id} (rw={int(bool(rw))})") from None


def _pack(fmt: str, values: tuple, what: str) -> bytes:
    if fmt == "":
        if values:
            raise ProtocolError(f"{what} takes no parameters")
        return b""
    if fmt == "str":
        if len(values) != 1:
            raise ProtocolError(f"{what} takes one string parameter, got {len(values)}")
        text = str(values[0])
        if not text.isascii() or "\x00" in text:
            raise ProtocolError(f"{what}: {text!r} is not ASCII without NUL")
        raw = text.encode("ascii") + b"\x00"
        if len(raw) > MAX_PARAMS:
            raise ProtocolError(f"{what}: string too long")
        return raw
    for v in values:
        # numbers.Real, not float: numpy.float32 NaN is not a float subclass
        if (
            isinstance(v, numbers.Real)
            and not isinstance(v, numbers.Integral)
            and not math.isfinite(v)
        ):
            raise ProtocolError(f"{what}: parameter {v!r} is not finite")
    try:
        return struct.pack(fmt, *values)
    except (struct.error, TypeError, OverflowError) as exc:  # OverflowError: beyond float32
        raise ProtocolError(f"{what}: bad parameters {values!r} ({exc})") from None


def _unpack(fmt: str, params: bytes, what: str) -> tuple:
    if fmt == "":
        return ()
    if fmt == "str":
        return (params.split(b"\x00", 1)[0].decode("ascii", errors="replace"),)
    if fmt == "bits":
        return (bytes(params),)
    size = struct.calcsize(fmt)
    if len(params) != size:
        raise ProtocolError(f"{what}: expected {size} parameter bytes, got {len(params)}")
    return struct.unpack(fmt, params)


def request(name: str, *values: object, queued: bool = False) -> Frame:
    """Build the request frame for the command ``name`` with typed parameter ``values``."""
    try:
        spec = COMMANDS[name]
    except KeyError:
        raise ProtocolError(f"unknown command {name!r}") from None
    if spec.queue == ALWAYS:
        queued = True
    elif spec.queue == NEVER and queued:
        raise ProtocolError(f"{name} cannot be queued")
    ctrl = (CTRL_RW if spec.rw else 0) | (CTRL_QUEUED if queued else 0)
    return Frame(spec.id, ctrl, _pack(spec.request, values, name))


def parse_request(frame: Frame) -> tuple[CommandSpec, tuple]:
    """Which command a request frame is, and its decoded parameters (used by the simulator).

    SetHOMECmd is accepted with its 4 reserved bytes (SDK) or with none (DobotLink).
    """
    spec = spec_for(frame.id, frame.rw)
    if frame.queued and spec.queue == NEVER:
        raise ProtocolError(f"{spec.name} cannot be queued")
    if spec.name == "SetHOMECmd" and not frame.params:
        return spec, (0,)
    return spec, _unpack(spec.request, frame.params, spec.name)


def reply(spec: CommandSpec, queued: bool, *values: object) -> Frame:
    """Build the reply frame a device sends for ``spec`` (used by the simulator)."""
    ctrl = (CTRL_RW if spec.rw else 0) | (CTRL_QUEUED if queued else 0)
    if queued:
        return Frame(spec.id, ctrl, _pack("<Q", values, spec.name))
    if spec.reply in ("bits", "str") and len(values) != 1:
        raise ProtocolError(f"{spec.name} reply takes one parameter, got {len(values)}")
    if spec.reply == "bits":
        if not isinstance(values[0], (bytes, bytearray, memoryview)):
            raise ProtocolError(f"{spec.name} reply needs a bitfield, got {values[0]!r}")
        return Frame(spec.id, ctrl, bytes(values[0]))
    if spec.reply == "str":
        return Frame(spec.id, ctrl, str(values[0]).encode("ascii", errors="replace"))
    return Frame(spec.id, ctrl, _pack(spec.reply, values, spec.name))


def parse_reply(spec: CommandSpec, frame: Frame, queued: bool) -> tuple:
    """Decode a reply's parameters; a queued command's reply is ``(queue_index,)``."""
    if frame.id != spec.id:
        raise ProtocolError(f"reply id {frame.id} does not match request {spec.name} ({spec.id})")
    if queued:
        return _unpack("<Q", frame.params, spec.name)
    return _unpack(spec.reply, frame.params, spec.name)


def matches(spec: CommandSpec, queued: bool, frame: Frame) -> bool:
    """Whether ``frame`` is the reply to a request for ``spec`` (same id and ctrl)."""
    ctrl = (CTRL_RW if spec.rw else 0) | (CTRL_QUEUED if queued else 0)
    return frame.id == spec.id and frame.ctrl == ctrl


# ---------------------------------------------------------------------------------------------
# Alarms
# ---------------------------------------------------------------------------------------------
def _alarm_names() -> dict[int, str]:
    names = {
        0x00: "reset",
        0x01: "undefined instruction",
        0x02: "file system error",
        0x03: "MCU-FPGA communication failure",
        0x04: "angle sensor error",
        0x48: "parallelogram positive limit",
        0x49: "parallelogram negative limit",
    }
    planning = ["inverse-kinematics singularity", "no inverse-kinematics solution",
                "inverse kinematics out of joint limits", "repeated point",
                "arc parameters invalid", "jump parameters invalid"]
    for i, what in enumerate(planning):
        names[0x10 + i] = f"planning: {what}"
    for i, what in enumerate(planning[:3]):
        names[0x20 + i] = f"motion: {what}"
    for axis in range(4):
        names[0x30 + axis] = f"J{axis + 1} overspeed"
        names[0x40 + 2 * axis] = f"J{axis + 1} positive limit"
        names[0x41 + 2 * axis] = f"J{axis + 1} negative limit"
        names[0x50 + axis] = f"J{axis + 1} lost steps"
        names[0x60 + axis] = f"J{axis + 1} driver alarm"
        names[0x64 + axis] = f"J{axis + 1} driver overflow"
        names[0x68 + axis] = f"J{axis + 1} following error"
    return names


ALARM_NAMES: dict[int, str] = _alarm_names()


def alarm(code: int) -> Alarm:
    """The ``Alarm`` for a code, named from the table (or ``unknown alarm``)."""
    return Alarm(code, ALARM_NAMES.get(code, "unknown alarm"))


def decode_alarms(bits: bytes) -> list[Alarm]:
    """Active alarms from a GetAlarmsState bitfield of any length: code = 8 x byte + bit."""
    return [alarm(8 * i + b) for i, byte in enumerate(bits) for b in range(8) if byte >> b & 1]


def encode_alarms(codes: set[int] | list[int], size: int = 16) -> bytes:
    """The bitfield for a set of alarm codes (at least ``size`` bytes)."""
    n = max([size] + [c // 8 + 1 for c in codes])
    out = bytearray(n)
    for c in codes:
        if c < 0:
            raise ProtocolError(f"alarm code {c} is negative")
        out[c // 8] |= 1 << (c % 8)
    return bytes(out)
