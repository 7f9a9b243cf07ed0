"""The Dobot Magician driver: the ``Arm`` interface over a serial or UDP ``Link``.

Exactly-once queued commands
----------------------------
Every motion goes through the arm's command queue, and each queued command is answered with its
queue index. When that answer is lost the driver cannot know whether the request or the reply was
lost, and a blind resend can run a motion twice. So it asks the arm: it queues a zero-length WAIT
(harmless however often it lands) and reads that probe's index ``k``. With ``base`` the last index
known before the lost command and ``n`` the commands since whose answers were lost (the command
plus any lost probes), ``k - base - 1`` of them were queued:

* none → the command never arrived: send it again;
* all ``n`` → it was queued, at ``base + 1``;
* some (only when probes were lost too) → the driver waits until the queue has executed through
  ``k`` and compares the arm's joints with the command's target and with where the arm was
  before: at the target → it ran, at the start → it did not (send again), anywhere else →
  ``CommandUncertainError`` (never a guess). Gripper and suction commands set a state, so they are
  simply resent.

Non-queued commands (queries, setters, queue control) are idempotent and retried as they are.
Every Cartesian target is checked with the kinematics before anything is sent.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from hal.arm import GRIP_ACTIONS, MOVE_MODES, Alarm, Arm, ArmInfo, Motion, Pose, check_finite
from hal.clock import Clock
from hal.dobot import protocol as p
from hal.dobot.kinematics import (
    LIMIT_PRESETS,
    SPEC_SHEET_LIMITS,
    JointLimits,
    MagicianKinematics,
)
from hal.dobot.link import Link, SerialLink, UdpLink
from hal.errors import (
    AlarmError,
    ArmError,
    CommandUncertainError,
    NotRespondingError,
    ProtocolError,
    UriError,
)
from hal.uri import DeviceUri, parse_bool, serial_target

_MODE_CODES = {"movj": p.PtpMode.MOVJ_XYZ, "movl": p.PtpMode.MOVL_XYZ, "jump": p.PtpMode.JUMP_XYZ}
_GRIP_PARAMS = {"open": (1, 0), "close": (1, 1), "off": (0, 0)}


@dataclass
class DobotConfig:
    """Driver settings (units: s, mm, deg, %).

    ``tool_mm`` is the end-effector bias sent with SetEndEffectorParams at connect (the Dobot
    demos' 59.7 mm for gripper and suction cup); ``home_mm`` the home position sent with
    SetHOMEParams; ``grip_dwell_s`` a queued pause after each gripper/suction command so that
    ``is_done`` means the jaws or the cup have acted.
    """

    timeout: float = 0.5
    retries: int = 5
    tool_mm: tuple[float, float, float] = (59.7, 0.0, 0.0)
    home_mm: tuple[float, float, float, float] = (200.0, 0.0, 50.0, 0.0)
    velocity_pct: float = 50.0
    acceleration_pct: float = 50.0
    joint_speed_dps: float = 200.0
    linear_speed_mm_s: float = 200.0
    jump_height_mm: float = 20.0
    grip_dwell_s: float = 0.5
    clear_on_connect: bool = True
    arrival_tol_deg: float = 1.0
    limits: JointLimits = SPEC_SHEET_LIMITS


class DobotArm(Arm):
    """A Dobot Magician behind a ``Link``. Use ``hal.open_arm`` rather than building it."""

    model = "dobot-magician"
    capabilities = frozenset({"gripper", "suction", "home", "movl", "jump", "queue"})

    def __init__(self, link: Link, config: DobotConfig | None = None, clock: Clock | None = None,
                 *, connect: bool = True) -> None:
        super().__init__(clock)
        self.link = link
        self.config = config or DobotConfig()
        self.kin = MagicianKinematics(tool_mm=tuple(self.config.tool_mm), limits=self.config.limits)
        self._tail = 0  # last queue index known to be assigned
        self._epoch = 0  # number of stop() calls
        self._done_at_stop: dict[int, int] = {}  # epoch -> last index executed when it stopped
        self._planned: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)  # joints after the queue runs
        self.stats = {"lost_replies": 0, "resent": 0, "probes": 0, "resolved_by_pose": 0}
        if connect:
            self.connect()

    # -- plumbing -----------------------------------------------------------------------------
    def _call(self, name: str, *values: object) -> tuple:
        """A non-queued command, retried until answered (they are all idempotent)."""
        spec = p.COMMANDS[name]
        frame = p.request(name, *values)
        for _ in range(self.config.retries + 1):
            rep = self.link.exchange(frame, lambda f: _is_reply(spec, False, f))
            if rep is not None:
                return p.parse_reply(spec, rep, False)
        raise NotRespondingError(
            f"the arm did not answer {name} ({self.config.retries + 1} tries, "
            f"{self.config.timeout:.2f} s each)"
        )

    def _send_queued_once(self, name: str, *values: object, after: int | None = None) -> int | None:
        """One attempt at queueing; the index, or ``None`` if no (fresh) answer came.

        An index not above ``after`` (default: the known tail) is a stale answer to an earlier
        request and counts as lost."""
        after = self._tail if after is None else after
        spec = p.COMMANDS[name]
        rep = self.link.exchange(
            p.request(name, *values, queued=True),
            lambda f: _is_reply(spec, True, f),
        )
        if rep is None:
            return None
        (index,) = p.parse_reply(spec, rep, True)
        return index if index > after else None

    def _queued(self, name: str, *values: object, target: Sequence[float] | None = None,
                state_setter: bool = False) -> int:
        """Queue a command exactly once; return its queue index."""
        for _ in range(self.config.retries + 1):
            base = self._tail
            index = self._send_queued_once(name, *values)
            if index is not None:
                self._tail = index
                return index
            self.stats["lost_replies"] += 1
            unknown = 1  # the command itself, then every probe whose answer is lost too
            for _ in range(self.config.retries + 1):
                self.stats["probes"] += 1
                k = self._send_queued_once("SetWAITCmd", 0)
                if k is not None:
                    break
                unknown += 1
            else:
                raise NotRespondingError(f"the arm stopped answering after {name} was sent")
            self._tail = k
            landed = k - base - 1
            if landed == unknown:
                return base + 1
            if landed > unknown:
                self._halt_queue()
                raise CommandUncertainError(
                    f"{landed} commands were queued where {unknown} were sent: is another "
                    "program using the arm? The queue was stopped."
                )
            if landed == 0 or state_setter:
                self.stats["resent"] += 1
                continue
            if self._ran_by_pose(name, target, k):
                return base + 1
            self.stats["resent"] += 1
        raise NotRespondingError(f"{name} could not be delivered ({self.config.retries + 1} tries)")

    def _ran_by_pose(self, name: str, target: Sequence[float] | None, k: int) -> bool:
        """After an ambiguous loss: did the command at ``base + 1`` run? Decided from where the
        arm ends up once the queue has executed through index ``k``."""
        self.stats["resolved_by_pose"] += 1
        if target is None:
            self._halt_queue()
            raise CommandUncertainError(f"cannot tell whether {name} was queued; queue stopped")
        before = self._planned
        timeout = 2.0 * self._estimate(before, target) + 5.0
        deadline = self.clock.now() + timeout
        while self._call("GetQueuedCmdCurrentIndex")[0] < k:
            if self.clock.now() > deadline:
                self._halt_queue()
                raise CommandUncertainError(
                    f"cannot tell whether {name} was queued (queue did not drain in "
                    f"{timeout:.1f} s); queue stopped"
                )
            self._check_alarms()
            self.clock.sleep(0.02)
        joints = self.pose().joints
        tol = self.config.arrival_tol_deg
        if _close(joints, target, tol):
            return True
        if _close(joints, before, tol):
            return False
        self._halt_queue()
        raise CommandUncertainError(
            f"cannot tell whether {name} ran: joints {_fmt(joints)} match neither the target "
            f"{_fmt(target)} nor the start {_fmt(before)}; queue stopped"
        )

    def _halt_queue(self) -> None:
        self._call("SetQueuedCmdForceStopExec")
        self._call("SetQueuedCmdClear")
        self._call("SetQueuedCmdStartExec")

    def _check_alarms(self) -> None:
        active = self.alarms()
        if active:
            raise AlarmError(active)

    def _estimate(self, j0: Sequence[float], j1: Sequence[float], mode: str = "movj") -> float:
        """Expected motion time (s) at the configured speeds; the arm adds acceleration."""
        v = self.config.joint_speed_dps * self.config.velocity_pct / 100.0
        t = max((abs(a - b) for a, b in zip(j0, j1)), default=0.0) / v
        if mode in ("movl", "jump"):
            d = math.dist(self.kin.forward(j0)[:3], self.kin.forward(j1)[:3])
            if mode == "jump":
                d += 2 * self.config.jump_height_mm
            t = max(t, d / (self.config.linear_speed_mm_s * self.config.velocity_pct / 100.0))
        return t + 0.1

    # -- connection ---------------------------------------------------------------------------
    def connect(self) -> None:
        """Bring the arm to a known state: queue cleared and running, speeds, tool, home."""
        c = self.config
        if c.clear_on_connect:
            self._call("SetQueuedCmdClear")
        self._call("SetQueuedCmdStartExec")
        self._call("SetEndEffectorParams", *map(float, c.tool_mm))
        self._call("SetPTPJointParams", *([float(c.joint_speed_dps)] * 4),
                   *([float(c.joint_speed_dps)] * 4))
        self._call("SetPTPCoordinateParams", float(c.linear_speed_mm_s), 200.0,
                   float(c.linear_speed_mm_s), 200.0)
        self._call("SetPTPJumpParams", float(c.jump_height_mm), 200.0)
        self._call("SetPTPCommonParams", float(c.velocity_pct), float(c.acceleration_pct))
        self._call("SetHOMEParams", *map(float, c.home_mm))
        self._tail = self._learn_tail()
        self._planned = self.pose().joints

    def _learn_tail(self) -> int:
        for _ in range(self.config.retries + 1):
            self.stats["probes"] += 1
            k = self._send_queued_once("SetWAITCmd", 0, after=-1)
            if k is not None:
                return k
        raise NotRespondingError(
            f"the arm does not answer ({self.config.retries + 1} tries, "
            f"{self.config.timeout:.2f} s each)"
        )

    def close(self) -> None:
        self.link.close()

    # -- queries ------------------------------------------------------------------------------
    def info(self) -> ArmInfo:
        major, minor, rev = self._call("GetDeviceVersion")
        return ArmInfo(
            model=self.model,
            name=self._call("GetDeviceName")[0],
            serial=self._call("GetDeviceSN")[0],
            firmware=f"{major}.{minor}.{rev}",
            capabilities=self.capabilities,
        )

    def pose(self) -> Pose:
        x, y, z, r, *joints = self._call("GetPose")
        return Pose(x, y, z, r, tuple(joints))

    def alarms(self) -> list[Alarm]:
        (bits,) = self._call("GetAlarmsState")
        return p.decode_alarms(bits)

    def clear_alarms(self) -> None:
        """Clear all alarms and drop the queue (an interrupted motion does not resume by itself;
        home after a limit alarm)."""
        self._call("ClearAllAlarmsState")
        self.stop()

    def check_target(self, x: float, y: float, z: float, r: float = 0.0) -> tuple[float, ...]:
        check_finite((x, y, z, r), ("x", "y", "z", "r"))
        return tuple(self.kin.inverse(x, y, z, r))

    def check_move(self, start: Sequence[float], target: Sequence[float], mode: str) -> None:
        check_finite(tuple(start) + tuple(target), ("x0", "y0", "z0", "r0", "x", "y", "z", "r"))
        self.kin.check_move(start, target, mode, self.config.jump_height_mm)  # target and path

    # -- commands -----------------------------------------------------------------------------
    def move_to(
        self, x: float, y: float, z: float, r: float = 0.0, *, mode: str = "movj"
    ) -> Motion:
        if mode not in MOVE_MODES:
            raise ValueError(f"unknown move mode {mode!r} (expected {', '.join(MOVE_MODES)})")
        joints = self.check_target(x, y, z, r)
        self.kin.check_path(self.kin.forward(self._planned), (x, y, z, r), mode,
                            self.config.jump_height_mm)
        self._check_alarms()
        return self._motion("move", "SetPTPCmd", (int(_MODE_CODES[mode]), float(x), float(y),
                                                   float(z), float(r)), joints, (x, y, z, r), mode)

    def move_joints(self, joints: Sequence[float]) -> Motion:
        joints = self.kin.limits.check(joints)  # 4 finite values inside the limits
        self._check_alarms()
        return self._motion("joints", "SetPTPCmd", (int(p.PtpMode.MOVJ_ANGLE), *joints), joints,
                            joints, "movj")

    def home(self) -> Motion:
        joints = self.check_target(*self.config.home_mm)
        self._check_alarms()
        return self._motion("home", "SetHOMECmd", (0,), joints, tuple(self.config.home_mm), "movj")

    def _motion(self, kind: str, name: str, values: tuple, joints: tuple, target: tuple,
                mode: str) -> Motion:
        expected = self._estimate(self._planned, joints, mode)
        index = self._queued(name, *values, target=joints)
        self._planned = tuple(joints)
        return Motion(kind, index, tuple(float(v) for v in target), self.clock.now(), expected,
                      self._epoch)

    def _actuator(self, kind: str, name: str, params: tuple[int, int]) -> Motion:
        self._queued(name, *params, state_setter=True)
        dwell_ms = int(round(self.config.grip_dwell_s * 1000))
        index = self._queued("SetWAITCmd", dwell_ms, state_setter=True)
        return Motion(kind, index, params, self.clock.now(), dwell_ms / 1000.0, self._epoch)

    def gripper(self, action: str) -> Motion:
        if action not in GRIP_ACTIONS:
            raise ValueError(f"unknown gripper action {action!r} (open, close or off)")
        return self._actuator(f"grip-{action}", "SetEndEffectorGripper", _GRIP_PARAMS[action])

    def suction(self, on: bool) -> Motion:
        return self._actuator("suction-on" if on else "suction-off", "SetEndEffectorSuctionCup",
                              (1, 1) if on else (0, 0))

    def stop(self) -> None:
        """Stop now (ForceStopExec), drop every queued command, restart the (empty) queue."""
        self._call("SetQueuedCmdForceStopExec")
        self._done_at_stop[self._epoch] = self._call("GetQueuedCmdCurrentIndex")[0]
        self._epoch += 1
        self._call("SetQueuedCmdClear")
        self._call("SetQueuedCmdStartExec")
        self._tail = self._learn_tail()  # the firmware may renumber after a clear
        self._planned = self.pose().joints

    # -- completion ---------------------------------------------------------------------------
    def is_done(self, motion: Motion) -> bool:
        if motion.epoch != self._epoch:
            if motion.index <= self._done_at_stop.get(motion.epoch, -1):
                return True
            raise ArmError(f"{motion.kind} (queue index {motion.index}) was cancelled by stop()")
        (current,) = self._call("GetQueuedCmdCurrentIndex")
        if current >= motion.index:
            return True
        self._check_alarms()
        return False


def _is_reply(spec: p.CommandSpec, queued: bool, frame: p.Frame) -> bool:
    """A frame with the request's id and ctrl whose parameters decode (a frame that passes the
    checksum by chance but has the wrong size is not the answer)."""
    if not p.matches(spec, queued, frame):
        return False
    try:
        p.parse_reply(spec, frame, queued)
    except ProtocolError:
        return False
    return True


def _close(a: Sequence[float], b: Sequence[float], tol: float) -> bool:
    return all(abs(x - y) <= tol for x, y in zip(a, b))


def _fmt(j: Sequence[float]) -> str:
    return "(" + ", ".join(f"{v:.1f}" for v in j) + ")"


# ---------------------------------------------------------------------------------------------
# URI factories
# ---------------------------------------------------------------------------------------------
def _config_options(uri: DeviceUri, extra: dict) -> tuple[DobotConfig, dict, dict[str, str]]:
    spec = {
        "timeout": float,
        "retries": int,
        "tool": float,
        "speed": float,
        "clear": parse_bool,
        "dwell": float,
        "limits": str,
        **extra,
    }
    known, rest = uri.pop_options(spec)
    cfg = DobotConfig()
    if "timeout" in known:
        cfg.timeout = known.pop("timeout")
        if not cfg.timeout > 0:
            raise UriError(f"{uri.raw}: timeout must be > 0")
    if "retries" in known:
        cfg.retries = known.pop("retries")
        if cfg.retries < 0:
            raise UriError(f"{uri.raw}: retries must be >= 0")
    if "tool" in known:
        cfg.tool_mm = (known.pop("tool"), 0.0, 0.0)
    if "speed" in known:
        cfg.velocity_pct = known.pop("speed")
        if not 0 < cfg.velocity_pct <= 100:
            raise UriError(f"{uri.raw}: speed must be a percentage in (0, 100]")
    if "clear" in known:
        cfg.clear_on_connect = known.pop("clear")
    if "dwell" in known:
        cfg.grip_dwell_s = known.pop("dwell")
    if "limits" in known:
        name = known.pop("limits")
        if name not in LIMIT_PRESETS:
            raise UriError(f"{uri.raw}: limits must be one of {', '.join(LIMIT_PRESETS)}")
        cfg.limits = LIMIT_PRESETS[name]
    return cfg, known, rest


def open_serial(uri: DeviceUri) -> DobotArm:
    """``dobot+serial:///dev/ttyUSB0?baud=115200&timeout=0.5&retries=5&tool=59.7&speed=50``.

    The target may be any pyserial URL (``dobot+serial://socket://127.0.0.1:7777``,
    ``dobot+serial://spy:///dev/ttyUSB0?file=log.txt``); options this driver does not know are
    handed to that URL.
    """
    cfg, known, rest = _config_options(uri, {"baud": int})
    target = serial_target(uri, rest, "dobot+serial:///dev/ttyUSB0")
    link = SerialLink(target, baudrate=known.get("baud", 115200), timeout=cfg.timeout)
    try:
        return DobotArm(link, cfg)
    except BaseException:
        link.close()
        raise


def open_udp(uri: DeviceUri) -> DobotArm:
    """``dobot+udp://192.168.4.1:8899?timeout=0.4&retries=5`` (port defaults to 8899)."""
    cfg, _, rest = _config_options(uri, {})
    if rest:
        raise UriError(f"{uri.raw}: unknown option(s) {', '.join(sorted(rest))}")
    host, sep, port = uri.target.rpartition(":")
    if not sep:
        host, port = uri.target, "8899"
    if not host:
        raise UriError(f"{uri.raw}: no host given (e.g. dobot+udp://192.168.4.1:8899)")
    try:
        port_n = int(port)
        if not 0 < port_n < 65536:
            raise ValueError
    except ValueError:
        raise UriError(f"{uri.raw}: bad port {port!r}") from None
    link = UdpLink(host, port_n, timeout=cfg.timeout)
    try:
        return DobotArm(link, cfg)
    except BaseException:
        link.close()
        raise
