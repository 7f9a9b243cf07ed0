"""``fake://``: an in-memory arm for tests, demos and the embedded default.

It behaves like a Dobot Magician without any wire: the same kinematics and limits, a command
queue executed one motion after another, motion time from distance and speed, poses interpolated
in joint space, and an exact record of every command (``commands``). Faults on demand:
``schedule_alarm`` raises an alarm at a given time (a motion in progress stops where it is),
``stall`` freezes motions (for timeouts) and ``disconnect`` makes every later call fail as an
arm that stopped answering.

Time comes from ``self.clock``: by default a ``ManualClock`` (``wait`` then returns at once,
advancing virtual time); ``fake://?realtime=1`` uses the system clock.

URI options: ``model`` (``magician``, the default, or ``dofbot``: the in-memory DOFBOT of
``hal.dofbot.fake``), ``speed`` (joint speed, deg/s, default 100), ``linear`` (mm/s, default
100), ``tool`` (mm, default 59.7), ``dwell`` (gripper/suction time, s, default 0.5),
``realtime``, ``limits`` (``spec``: the spec sheet's joint ranges, default; ``ros2``:
magician_ros2's). ``arm.model`` and ``info().model`` say which arm is faked: ``fake-magician``
or ``fake-dofbot`` (``info().name``: ``fake Dobot Magician`` / ``fake DOFBOT``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from hal.arm import GRIP_ACTIONS, MOVE_MODES, Alarm, Arm, ArmInfo, Motion, Pose, check_finite
from hal.clock import Clock, ManualClock, SystemClock
from hal.dobot.kinematics import LIMIT_PRESETS, SPEC_SHEET_LIMITS, MagicianKinematics
from hal.dobot.protocol import alarm
from hal.errors import (
    AlarmError,
    ArmError,
    MotionInterrupted,
    MotionNotExecuted,
    NotRespondingError,
)
from hal.movecache import CheckedMoves
from hal.uri import DeviceUri, parse_bool


@dataclass(frozen=True)
class FakeCommand:
    """One command the fake arm received: clock time, name and arguments."""

    t: float
    name: str
    args: tuple = ()


@dataclass
class _Job:
    motion: Motion
    start_joints: tuple[float, ...]
    end_joints: tuple[float, ...]
    duration: float
    start: float | None = None  # set when it begins executing


@dataclass
class FakeArm(Arm):
    """An in-memory Dobot-like arm; see the module docstring."""

    clock: Clock = field(default_factory=ManualClock)
    kin: MagicianKinematics = field(
        default_factory=lambda: MagicianKinematics(tool_mm=(59.7, 0.0, 0.0),
                                                   limits=SPEC_SHEET_LIMITS))
    joint_speed_dps: float = 100.0
    linear_speed_mm_s: float = 100.0
    jump_height_mm: float = 20.0
    dwell_s: float = 0.5
    home_mm: tuple[float, float, float, float] = (200.0, 0.0, 50.0, 0.0)

    model = "fake-magician"
    capabilities = frozenset({"gripper", "suction", "home", "movl", "jump", "queue"})

    def __post_init__(self) -> None:
        self.commands: list[FakeCommand] = []
        self.gripper_state = "off"
        self.suction_on = False
        self.connected = True
        self._alarms: set[int] = set()
        self._scheduled: list[tuple[float, int]] = []
        self._joints = tuple(self.kin.inverse(*self.home_mm))
        self._queue: list[_Job] = []
        self._index = 0
        self._epoch = 0
        self._done_index = 0
        self._done_at_stop: dict[int, int] = {}
        self._running_at_stop: dict[int, int] = {}  # epoch -> the motion a stop cut short
        self._stalled_at: float | None = None
        #: moves whose path ``check_move`` passed: ``move_to`` does not check those again
        self.checked_moves = CheckedMoves()

    # -- faults -------------------------------------------------------------------------------
    def schedule_alarm(self, code: int, after_s: float = 0.0) -> None:
        """Raise alarm ``code`` ``after_s`` seconds from now (clock time)."""
        self._scheduled.append((self.clock.now() + after_s, code))

    def stall(self, stalled: bool = True) -> None:
        """A stalled arm answers but its motions make no progress (a jammed joint, an obstacle):
        for testing motion timeouts. ``stall(False)`` lets them continue."""
        self._advance()
        now = self.clock.now()
        if stalled and self._stalled_at is None:
            self._stalled_at = now
        elif not stalled and self._stalled_at is not None:
            for job in self._queue:
                if job.start is not None:
                    job.start += now - self._stalled_at
            self._free_at += now - self._stalled_at
            self._stalled_at = None

    def disconnect(self) -> None:
        """From now on every call raises ``NotRespondingError``."""
        self.connected = False

    def reconnect(self) -> None:
        self.connected = True

    # -- the executor -------------------------------------------------------------------------
    def _record(self, name: str, *args: object) -> None:
        if not self.connected:
            raise NotRespondingError(f"fake arm is disconnected ({name} not delivered)")
        self.commands.append(FakeCommand(self.clock.now(), name, tuple(args)))

    def _advance(self) -> None:
        now = self.clock.now() if self._stalled_at is None else self._stalled_at
        alarm_t = min((t for t, _ in self._scheduled), default=math.inf)
        t = min(now, alarm_t)
        while self._queue and not self._alarms:
            job = self._queue[0]
            if job.start is None:
                job.start = self._free_at
            end = job.start + job.duration
            if end > t:
                break
            self._joints = job.end_joints
            self._done_index = job.motion.index
            self._free_at = end
            self._queue.pop(0)
        if alarm_t <= now:
            if self._queue and self._queue[0].start is not None and not self._alarms:
                self._joints = self._interp(self._queue[0], alarm_t)
                self._queue[0].start_joints = self._joints
                self._queue[0].start = None
                self._queue[0].duration *= 0.5  # what is left, roughly
            self._alarms.update(c for tt, c in self._scheduled if tt <= now)
            self._scheduled = [(tt, c) for tt, c in self._scheduled if tt > now]
        if not self._queue:
            self._free_at = now

    _free_at: float = 0.0

    @staticmethod
    def _interp(job: _Job, t: float) -> tuple[float, ...]:
        if job.start is None or job.duration <= 0:
            return job.start_joints
        f = min(1.0, max(0.0, (t - job.start) / job.duration))
        return tuple(a + (b - a) * f for a, b in zip(job.start_joints, job.end_joints))

    def _planned(self) -> tuple[float, ...]:
        return self._queue[-1].end_joints if self._queue else self._joints

    def _enqueue(self, kind: str, joints: tuple, target: tuple, duration: float) -> Motion:
        self._advance()
        if not self._queue:
            self._free_at = self.clock.now()
        self._index += 1
        m = Motion(kind, self._index, tuple(float(v) for v in target), self.clock.now(),
                   duration, self._epoch)
        self._queue.append(_Job(m, self._planned(), tuple(joints), duration))
        self._advance()
        return m

    def _duration(self, j0: Sequence[float], j1: Sequence[float], mode: str) -> float:
        t = max((abs(a - b) for a, b in zip(j0, j1)), default=0.0) / self.joint_speed_dps
        if mode in ("movl", "jump"):
            d = math.dist(self.kin.forward(j0)[:3], self.kin.forward(j1)[:3])
            if mode == "jump":
                d += 2 * self.jump_height_mm
            t = max(t, d / self.linear_speed_mm_s)
        return t

    # -- Arm ----------------------------------------------------------------------------------
    def info(self) -> ArmInfo:
        self._record("info")
        return ArmInfo(self.model, "fake Dobot Magician", "FAKE-0001", "0", self.capabilities)

    def pose(self) -> Pose:
        self._record("pose")
        self._advance()
        joints = self._joints
        if self._queue and self._queue[0].start is not None and not self._alarms:
            joints = self._interp(self._queue[0], self.clock.now())
        x, y, z, r = self.kin.forward(joints)
        return Pose(x, y, z, r, tuple(joints))

    def alarms(self) -> list[Alarm]:
        self._record("alarms")
        self._advance()
        return [alarm(c) for c in sorted(self._alarms)]

    def clear_alarms(self) -> None:
        self._record("clear_alarms")
        self._advance()
        self._alarms.clear()
        self._stop_queue()

    def check_target(self, x: float, y: float, z: float, r: float = 0.0) -> tuple[float, ...]:
        check_finite((x, y, z, r), ("x", "y", "z", "r"))
        return tuple(self.kin.inverse(x, y, z, r))

    def check_move(self, start: Sequence[float], target: Sequence[float], mode: str) -> None:
        check_finite(tuple(start) + tuple(target), ("x0", "y0", "z0", "r0", "x", "y", "z", "r"))
        self.kin.check_move(start, target, mode, self.jump_height_mm)  # target and path
        self.checked_moves.valid_for(self.kin, self.jump_height_mm)
        self.checked_moves.remember(start, target, mode)

    def _refuse_if_alarm(self) -> None:
        self._advance()
        if self._alarms:
            raise AlarmError([alarm(c) for c in sorted(self._alarms)])

    def move_to(
        self, x: float, y: float, z: float, r: float = 0.0, *, mode: str = "movj"
    ) -> Motion:
        if mode not in MOVE_MODES:
            raise ValueError(f"unknown move mode {mode!r} (expected {', '.join(MOVE_MODES)})")
        joints = self.check_target(x, y, z, r)
        if not self.connected:
            raise NotRespondingError("fake arm is disconnected")
        start = self.kin.forward(self._planned())
        self.checked_moves.valid_for(self.kin, self.jump_height_mm)
        if not self.checked_moves.covers(start, (x, y, z, r), mode):  # see hal.movecache
            self.kin.check_path(start, (x, y, z, r), mode, self.jump_height_mm)
        self._refuse_if_alarm()
        self._record("move_to", float(x), float(y), float(z), float(r), mode)
        return self._enqueue("move", joints, (x, y, z, r),
                             self._duration(self._planned(), joints, mode))

    def move_joints(self, joints: Sequence[float]) -> Motion:
        joints = self.kin.limits.check(joints)  # 4 finite values inside the limits
        self._refuse_if_alarm()
        self._record("move_joints", *joints)
        return self._enqueue("joints", joints, joints, self._duration(self._planned(), joints,
                                                                      "movj"))

    def home(self) -> Motion:
        joints = self.check_target(*self.home_mm)
        self._refuse_if_alarm()
        self._record("home")
        return self._enqueue("home", joints, self.home_mm,
                             self._duration(self._planned(), joints, "movj"))

    def gripper(self, action: str) -> Motion:
        if action not in GRIP_ACTIONS:
            raise ValueError(f"unknown gripper action {action!r} (open, close or off)")
        self._record("gripper", action)
        self.gripper_state = action
        return self._enqueue(f"grip-{action}", self._planned(), (), self.dwell_s)

    def suction(self, on: bool) -> Motion:
        self._record("suction", bool(on))
        self.suction_on = bool(on)
        return self._enqueue("suction-on" if on else "suction-off", self._planned(), (),
                             self.dwell_s)

    def _stop_queue(self) -> None:
        if self._queue and self._queue[0].start is not None:
            self._joints = self._interp(self._queue[0], self.clock.now())
            self._running_at_stop[self._epoch] = self._queue[0].motion.index
        self._done_at_stop[self._epoch] = self._done_index
        self._epoch += 1
        self._queue.clear()

    def stop(self) -> None:
        self._record("stop")
        self._advance()
        self._stop_queue()

    def is_done(self, motion: Motion) -> bool:
        if not self.connected:
            raise NotRespondingError("fake arm is disconnected")
        self._advance()
        if motion.epoch != self._epoch:
            if motion.index <= self._done_at_stop.get(motion.epoch, -1):
                return True
            if self._running_at_stop.get(motion.epoch) == motion.index:
                raise MotionInterrupted(f"{motion.kind} (index {motion.index}) was cancelled "
                                        "by stop() part of the way")
            raise MotionNotExecuted(f"{motion.kind} (index {motion.index}) was cancelled by "
                                    "stop() before it started")
        if self._done_index >= motion.index:
            return True
        if self._alarms:
            raise AlarmError([alarm(c) for c in sorted(self._alarms)])
        return False


def open_fake(uri: DeviceUri) -> FakeArm:
    """``fake://`` (see the module docstring for the options)."""
    opts = uri.options_as({"speed": float, "linear": float, "tool": float, "dwell": float,
                           "realtime": parse_bool, "model": str, "limits": str})
    if opts.get("limits", "spec") not in LIMIT_PRESETS:
        raise ArmError(f"{uri.raw}: limits must be one of {', '.join(LIMIT_PRESETS)}")
    if opts.get("model") == "dofbot" and uri.target in ("", "dofbot"):
        from hal.dofbot.fake import open_fake_dofbot

        try:
            return open_fake_dofbot(opts, SystemClock() if opts.get("realtime") else ManualClock())
        except ValueError as exc:
            raise ArmError(f"{uri.raw}: {exc}") from None
    if opts.get("model", "magician") != "magician" or uri.target not in ("", "magician"):
        raise ArmError(f"{uri.raw}: the fake arm models the Dobot Magician (model=magician) "
                       "and the DOFBOT (model=dofbot)")
    kw = {}
    if "speed" in opts:
        kw["joint_speed_dps"] = opts["speed"]
    if "linear" in opts:
        kw["linear_speed_mm_s"] = opts["linear"]
    if "dwell" in opts:
        kw["dwell_s"] = opts["dwell"]
    for k in ("joint_speed_dps", "linear_speed_mm_s"):
        if k in kw and not kw[k] > 0:
            raise ArmError(f"{uri.raw}: speeds must be > 0")
    arm = FakeArm(
        clock=SystemClock() if opts.get("realtime") else ManualClock(),
        kin=MagicianKinematics(tool_mm=(opts.get("tool", 59.7), 0.0, 0.0),
                               limits=LIMIT_PRESETS[opts.get("limits", "spec")]),
        **kw,
    )
    return arm
