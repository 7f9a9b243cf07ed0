"""``fake://?model=dofbot``: an in-memory DOFBOT Pro (six servos) for replay tests and the
track-and-grasp simulator.

Frames and units as ``hal.dofbot.driver``: Cartesian targets in mm in the DOFBOT arm frame
(+y the arm's front), ``r`` the wrist roll (servo 5 = r + 90), joints the six servo angles in
degrees (servo 6 the gripper: open 30, grasp 125, release 90). Kinematics and limits are
``DofbotKinematics``'s.

Like the board, a new command *retargets* the servos it addresses at once (there is no queue):
each servo moves linearly from where it is to its new target over the command's time, which is
the largest travel / ``speed_dps`` (at least ``min_move_s``; the gripper at least ``gripper_s``).
A motion is done when its time is over; one whose servos a later command retargets before
then is *superseded* and one still running at a ``stop()`` (or an alarm that ``clear_alarms``
clears) is *cancelled*: ``is_done`` raises ``MotionInterrupted`` (sent, not executed) saying
which, as the driver does.
``joints()``/``pose()`` read back the true interpolated angles at the clock's time
(``angles()``), as the board's read-back does. Every command is
recorded (``commands``, as ``hal.fake.FakeCommand``). Faults on demand, as ``hal.fake.FakeArm``:
``schedule_alarm`` (the real board has no alarms; this stands for any motion failure: servos
freeze where they are and ``is_done`` raises ``AlarmError``), ``stall`` (servos make no
progress) and ``disconnect``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from hal.arm import Alarm, Arm, ArmInfo, Motion, Pose, check_finite
from hal.clock import Clock, ManualClock
from hal.dofbot.kinematics import DofbotKinematics
from hal.errors import (
    AlarmError,
    MotionInterrupted,
    NotRespondingError,
    NotSupportedError,
    UnreachableError,
)
from hal.fake import FakeCommand

GRIPPER_ANGLES = {"open": 30.0, "close": 125.0, "off": 90.0, "release": 90.0}
SPANS = (180.0, 180.0, 180.0, 180.0, 270.0, 180.0)
_NAMES = [f"s{i}" for i in range(1, 7)]
_KEEP = 1024  #: finished / superseded motions remembered (tracking sends one every frame)


@dataclass
class _Servo:
    start: float
    target: float
    t0: float = 0.0
    duration: float = 0.0

    def at(self, t: float) -> float:
        if self.duration <= 0 or t >= self.t0 + self.duration:
            return self.target
        f = max(0.0, (t - self.t0) / self.duration)
        return self.start + (self.target - self.start) * f


@dataclass
class FakeDofbot(Arm):
    """An in-memory DOFBOT; see the module docstring."""

    clock: Clock = field(default_factory=ManualClock)
    kin: DofbotKinematics = field(default_factory=DofbotKinematics)
    speed_dps: float = 90.0
    min_move_s: float = 0.1
    gripper_s: float = 0.5
    start: tuple[float, ...] = (90.0, 90.0, 90.0, 90.0, 90.0, 90.0)
    home_joints: tuple[float, ...] = (90.0, 90.0, 90.0, 90.0, 90.0, 90.0)

    model = "fake-dofbot"
    capabilities = frozenset({"gripper", "gripper-angle", "buzzer", "home"})

    def __post_init__(self) -> None:
        self.commands: list[FakeCommand] = []
        self.connected = True
        self._servos = [_Servo(float(a), float(a)) for a in self.start]
        self._index = 0
        self._epoch = 0
        self._ends: dict[int, float] = {}  # motion index -> clock time its servos arrive
        self._running: dict[int, dict[int, float]] = {}  # unfinished motion -> servo targets
        self._superseded: dict[int, int] = {}  # motion index -> the one that retargeted it
        self._stopped_at: dict[int, float] = {}  # epoch -> clock time its motions were halted
        self._alarm_t = 0.0
        self._alarms: set[int] = set()
        self._scheduled: list[tuple[float, int]] = []
        self._stalled_at: float | None = None
        self.buzzes: list[float] = []

    # -- faults -------------------------------------------------------------------------------
    def schedule_alarm(self, code: int = 1, after_s: float = 0.0) -> None:
        """Raise alarm ``code`` ``after_s`` seconds from now: servos freeze where they are."""
        self._scheduled.append((self.clock.now() + after_s, code))

    def stall(self, stalled: bool = True) -> None:
        """Servos stop making progress (``stall(False)``: they go on)."""
        now = self.clock.now()
        if stalled and self._stalled_at is None:
            self._freeze(now)
            self._stalled_at = now
        elif not stalled and self._stalled_at is not None:
            self._stalled_at = None

    def disconnect(self) -> None:
        """From now on every call raises ``NotRespondingError``."""
        self.connected = False

    def reconnect(self) -> None:
        self.connected = True

    # -- internals ----------------------------------------------------------------------------
    def _check(self, name: str) -> None:
        if not self.connected:
            raise NotRespondingError(f"fake DOFBOT is disconnected ({name} not delivered)")

    def _record(self, name: str, *args: object) -> None:
        self._check(name)
        self.commands.append(FakeCommand(self.clock.now(), name, tuple(args)))

    def _freeze(self, t: float) -> None:
        for s in self._servos:
            a = s.at(t)
            s.start = s.target = a
            s.duration = 0.0

    def _advance(self) -> None:
        if not self._scheduled:
            return
        now = self.clock.now()
        due = [(t, c) for t, c in self._scheduled if t <= now]
        if due:
            self._alarm_t = min(t for t, _ in due)
            self._freeze(self._alarm_t)
            self._alarms.update(c for _, c in due)
            self._scheduled = [(t, c) for t, c in self._scheduled if t > now]

    def angles(self) -> tuple[float, ...]:
        """The six servo angles now (deg)."""
        self._advance()
        t = self.clock.now() if self._stalled_at is None else self._stalled_at
        return tuple([s.at(t) for s in self._servos])

    def planned(self) -> tuple[float, ...]:
        """Where each servo was last sent (deg)."""
        return tuple(s.target for s in self._servos)

    def _refuse_if_alarm(self) -> None:
        self._advance()
        if self._alarms:
            raise AlarmError(self.alarms_now())

    def alarms_now(self) -> list[Alarm]:
        return [Alarm(c, f"fake DOFBOT alarm {c}") for c in sorted(self._alarms)]

    def _send(self, kind: str, targets: dict[int, float], shown: tuple, min_s: float) -> Motion:
        now = self.clock.now()
        current = self.angles()
        travel = 0.0
        for i, a in targets.items():
            travel = max(travel, abs(a - current[i]))
        duration = max(min_s, travel / self.speed_dps)
        for i, a in targets.items():  # retarget in place (this runs every camera frame)
            sv = self._servos[i]
            sv.start, sv.target, sv.t0, sv.duration = current[i], float(a), now, duration
        self._index += 1
        self._supersede(self._index, targets, now)
        self._ends[self._index] = now + duration
        self._running[self._index] = {i: float(a) for i, a in targets.items()}
        for d in (self._ends, self._superseded):
            while len(d) > _KEEP:
                del d[next(iter(d))]
        return Motion(kind, self._index, tuple(map(float, shown)), now, duration,
                      self._epoch)

    def _supersede(self, index: int, targets: dict[int, float], now: float) -> None:
        """Motions still running that ``targets`` sends a servo of elsewhere will not arrive."""
        for old, servos in list(self._running.items()):
            if self._ends.get(old, 0.0) <= now + 1e-9:
                del self._running[old]  # finished already
            elif any(i in servos and abs(servos[i] - float(a)) > 1e-6
                     for i, a in targets.items()):
                del self._running[old]
                self._superseded[old] = index

    def _cancel_running(self, t: float) -> None:
        """Motions of this epoch not finished by clock time ``t`` are cancelled."""
        self._stopped_at[self._epoch] = t
        self._epoch += 1
        self._running.clear()

    # -- Arm ----------------------------------------------------------------------------------
    def info(self) -> ArmInfo:
        self._record("info")
        return ArmInfo(self.model, "fake DOFBOT", "FAKE-DOFBOT-0001", "0", self.capabilities)

    def pose(self) -> Pose:
        self._record("pose")
        a = self.angles()
        tool = self.kin.forward(a)
        return Pose(tool.x, tool.y, tool.z, tool.roll, a)

    def joints(self) -> tuple[float, ...]:
        """The six servo angles read back *now*: where each servo actually is on its linear
        move at the clock's time (not where it was last sent; that is ``planned``). Like the
        board's read-back it is not recorded as a command."""
        self._check("joints")
        return self.angles()

    def alarms(self) -> list[Alarm]:
        self._record("alarms")
        self._advance()
        return self.alarms_now()

    def clear_alarms(self) -> None:
        """Clear the alarms; the motions they interrupted are cancelled (they do not resume)."""
        self._record("clear_alarms")
        self._advance()
        if self._alarms:
            self._cancel_running(self._alarm_t)
        self._alarms.clear()

    def check_target(self, x: float, y: float, z: float, r: float = 0.0, *,
                     pitch: float | None = None) -> tuple[float, ...]:
        check_finite((x, y, z, r), ("x", "y", "z", "r"))
        return self.kin.inverse(x, y, z, r, pitch=pitch, near=self.planned()[:5]).servos

    def move_to(self, x: float, y: float, z: float, r: float = 0.0, *, mode: str = "movj",
                pitch: float | None = None) -> Motion:
        if mode != "movj":
            raise NotSupportedError(f"the DOFBOT moves servos directly: mode {mode!r} is not "
                                    "available (movj)")
        servos = self.check_target(x, y, z, r, pitch=pitch)
        self._refuse_if_alarm()
        self._record("move_to", float(x), float(y), float(z), float(r))
        return self._send("move", dict(enumerate(servos)), (x, y, z, r), self.min_move_s)

    def move_joints(self, joints: Sequence[float]) -> Motion:
        vals = list(map(float, joints))
        if len(vals) not in (5, 6):
            raise UnreachableError(f"the DOFBOT takes 5 or 6 servo angles, got {len(vals)}",
                                   limit="joints")
        check_finite(vals, _NAMES[:len(vals)])
        for i, v in enumerate(vals):
            if not 0.0 <= v <= SPANS[i]:
                raise UnreachableError(f"servo {i + 1} would be {v:g} deg, outside "
                                       f"0..{SPANS[i]:g} deg", limit=f"servo {i + 1}")
        self.kin.limits.check(vals[:5])
        self._refuse_if_alarm()
        self._record("move_joints", *vals)
        return self._send("joints", dict(enumerate(vals)), tuple(vals), self.min_move_s)

    def home(self) -> Motion:
        self._refuse_if_alarm()
        self._record("home")
        return self._send("home", dict(enumerate(self.home_joints)), self.home_joints,
                          self.min_move_s)

    def gripper(self, action: str) -> Motion:
        if action not in GRIPPER_ANGLES:
            raise ValueError(f"unknown gripper action {action!r} (open, close, off or release)")
        return self.gripper_angle(GRIPPER_ANGLES[action], kind=f"grip-{action}")

    def gripper_angle(self, angle: float, *, kind: str = "grip") -> Motion:
        a = float(angle)
        if not 0.0 <= a <= 180.0:
            raise UnreachableError(f"servo 6 would be {a:g} deg, outside 0..180", limit="servo 6")
        self._refuse_if_alarm()
        self._record("gripper", a)
        return self._send(kind, {5: a}, (a,), self.gripper_s)

    def buzzer(self, seconds: float) -> None:
        if not 0 <= seconds <= 5:
            raise ValueError(f"buzzer time must be 0..5 s, got {seconds!r}")
        self._record("buzzer", float(seconds))
        self.buzzes.append(self.clock.now())

    def stop(self) -> None:
        """Hold every servo where it is; motions not finished by now are cancelled."""
        self._record("stop")
        self._advance()
        now = self.clock.now() if self._stalled_at is None else self._stalled_at
        self._freeze(now)
        self._cancel_running(now)

    def is_done(self, motion: Motion) -> bool:
        """True once the motion's time is over; ``AlarmError`` while an alarm is active;
        ``MotionInterrupted`` for a motion superseded by a later one or cancelled by
        ``stop()``."""
        self._check("is_done")
        self._advance()
        if self._alarms:
            raise AlarmError(self.alarms_now())
        later = self._superseded.get(motion.index)
        if later is not None:
            raise MotionInterrupted(
                f"{motion.kind} (motion {motion.index}) was superseded by motion {later}: the "
                "DOFBOT has no queue, a new command retargets the servos it addresses")
        if motion.epoch != self._epoch:
            end = self._ends.get(motion.index, math.inf)
            if end <= self._stopped_at.get(motion.epoch, -math.inf) + 1e-9:
                return True  # it had finished before the stop
            raise MotionInterrupted(
                f"{motion.kind} (motion {motion.index}) was cancelled by stop()")
        if self._stalled_at is not None:
            return False
        return self.clock.now() >= self._ends.get(motion.index, math.inf) - 1e-9


def open_fake_dofbot(opts: dict, clock: Clock) -> FakeDofbot:
    """The fake DOFBOT for ``fake://?model=dofbot`` (option ``speed``: servo speed, deg/s)."""
    kw = {}
    if "speed" in opts:
        if not opts["speed"] > 0:
            raise ValueError("speed must be > 0")
        kw["speed_dps"] = opts["speed"]
    if "dwell" in opts:
        kw["gripper_s"] = opts["dwell"]
    return FakeDofbot(clock=clock, **kw)
