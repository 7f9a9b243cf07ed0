"""The DOFBOT driver: the ``Arm`` interface over a ``ServoBus`` (I2C on the Pro, serial on the SE).

Frames and units: Cartesian targets are millimetres in the **DOFBOT arm frame** (the URDF base
frame: +y the arm's front, +z up; ``hal.dofbot.kinematics.to_x_forward`` maps it to the project's
x-forward frame), and ``r`` is the **wrist roll** in degrees (servo 5 = r + 90). Joint values are
the six **servo angles** in degrees as the vendor uses them (1-4 and 6 in 0..180, 5 in 0..270;
servo 6 is the gripper). ``Pose.joints`` holds the six read-back angles.

Motion completion without a completion signal: each move gets a duration from the largest servo
travel and ``speed_dps`` (the board moves all servos over that time). ``is_done`` is False until
that time has passed on the clock, then reads the moving servos back (one read each, never
blocking longer than the bus's 3 ms read wait per servo) until every one is within
``arrival_tol_deg`` of its command; ``arrival_timeout_s`` later it raises ``MotionTimeout`` naming
the servo(s) that did not arrive and where they are. The gripper is done when it arrives *or*
has moved and then stopped short (jaws closed on an object); an arm move whose gripper angle is
unchanged does not check servo 6 (it may be holding something). ``wait`` blocks on the clock.

There is no queue: a new command retargets the servos it addresses at once, so an unfinished
motion that a later one sends a servo of elsewhere is *superseded* (``is_done`` raises
``MotionInterrupted`` saying so rather than waiting for an arrival that cannot come); ``stop``
cancels the motions that had not arrived (``MotionInterrupted``; those found arrived in its
read-back are done).

Never "done" unless the servos got there. The board acknowledges nothing, so a write lost on the
way, a stuck servo or another client (a second process on the same I2C bus) sending a servo
elsewhere all look the same: the servo is not at its command when it should be. At the arrival
timeout the error says what the read-back shows (``MotionError.sent``): ``ServosDidNotMove``
(``MotionNotExecuted`` and ``MotionTimeout``: every servo that had to move reads back where it
started, so the motion did not run and will not) or ``ServosOffTarget`` (``MotionUncertain`` and
``MotionTimeout``: some servo moved, or did not answer, and is not at its command). A write the
bus could not complete raises ``MotionLinkLost`` (it may have reached the board), or
``MotionNotSent`` when the bus knows nothing of the motion went out; a board that stops
answering the read-back of a sent motion is ``MotionLinkLost`` too (``is_done`` may be asked
again: it reads again).

No suction cup and no alarms (the board reports none); ``stop`` commands every servo to hold
where it is read to be. ``buzzer`` (at most 5 s per beep, the board's limit), ``torque(on)`` and
``rgb`` are extra capabilities.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from hal.arm import Alarm, Arm, ArmInfo, Motion, Pose, check_finite
from hal.clock import Clock, SystemClock
from hal.dofbot import bus as b
from hal.dofbot import servos as sv
from hal.dofbot.kinematics import DofbotKinematics, ServoLimits
from hal.errors import (
    ArmError,
    MotionError,
    MotionInterrupted,
    MotionLinkLost,
    MotionNotExecuted,
    MotionTimeout,
    MotionUncertain,
    NotRespondingError,
    NotSupportedError,
    UnreachableError,
    UriError,
)
from hal.uri import DeviceUri, serial_target

GRIPPER = 6


class ServosDidNotMove(MotionNotExecuted, MotionTimeout):
    """At the arrival timeout every servo the motion had to move reads back where it started:
    the write was lost or the servos are stuck; the motion did not run and will not."""


class ServosOffTarget(MotionUncertain, MotionTimeout):
    """At the arrival timeout a servo is away from its command after moving (blocked, or sent
    elsewhere by another client) or does not answer: where the arm is must be looked at."""


@dataclass
class DofbotConfig:
    """Driver settings (units: deg, deg/s, ms, s).

    ``speed_dps``: servo speed used to turn the largest travel into a move time;
    ``min_move_ms``: shortest move time sent; ``arrival_tol_deg``: read-back tolerance;
    ``arrival_timeout_s``: how long after the expected end a servo may still arrive;
    ``gripper_*``: servo 6 angles (the seed's 30 open, 125 grasp, 90 release) and move time;
    ``home``: the six servo angles ``home()`` moves to (the vendor's upright start posture);
    ``limits``: servo ranges for Cartesian and joint moves (servo 6 always 0..180).
    """

    speed_dps: float = 90.0
    min_move_ms: int = 100
    arrival_tol_deg: float = 2.0
    arrival_timeout_s: float = 1.5
    poll_s: float = 0.02
    gripper_open: float = 30.0
    gripper_grasp: float = 125.0
    gripper_release: float = 90.0
    gripper_ms: int = 500
    gripper_stall_deg: float = 0.5
    home: tuple[float, ...] = (90.0, 90.0, 90.0, 90.0, 90.0, 90.0)
    limits: ServoLimits = field(default_factory=ServoLimits)
    model: str = "dofbot"  #: the factories default it to dofbot-pro (I2C) / dofbot-se (serial)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed_dps) and self.speed_dps > 0):
            raise ValueError(f"speed_dps must be positive, got {self.speed_dps}")
        if not self.arrival_tol_deg > 0:
            raise ValueError(f"arrival_tol_deg must be positive, got {self.arrival_tol_deg}")
        if not self.arrival_timeout_s >= 0:
            raise ValueError(f"arrival_timeout_s must be >= 0, got {self.arrival_timeout_s}")
        for name in ("gripper_open", "gripper_grasp", "gripper_release"):
            sv.check_angle(GRIPPER, getattr(self, name))


@dataclass
class _Progress:
    """What ``is_done`` knows about a motion: the servos still to arrive and their readings."""

    targets: dict[int, float]
    pending: set[int]
    start: dict[int, float | None] = field(default_factory=dict)
    stall_ok: frozenset[int] = frozenset()
    last: dict[int, float | None] = field(default_factory=dict)
    last_t: dict[int, float] = field(default_factory=dict)
    end: float = 0.0  #: clock time (s) the motion is expected to have finished


class DofbotArm(Arm):
    """A DOFBOT behind a ``ServoBus``. ``hal.open_arm("dofbot+i2c://...")`` builds one; tests
    inject an emulated bus: ``DofbotArm(I2CBus(EmulatedSMBus(clock=clk)), clock=clk)``.

    ``connect`` (by default at construction) reads every servo once, the start of the first
    move's travel; a board where no servo answers raises ``NotRespondingError``. The URI
    factories do not connect (``hal.open_arm`` injects its clock only after building the arm):
    the first command reads what it needs."""

    capabilities = frozenset({"gripper", "gripper-angle", "buzzer", "torque", "rgb", "home"})

    def __init__(self, bus: b.ServoBus, config: DofbotConfig | None = None,
                 clock: Clock | None = None, *, connect: bool = True,
                 kinematics: DofbotKinematics | None = None) -> None:
        self.bus = bus
        self.config = config or DofbotConfig()
        super().__init__(clock or getattr(bus, "clock", None) or SystemClock())
        self.model = self.config.model
        self.kin = kinematics or DofbotKinematics(limits=self.config.limits)
        self._planned: list[float | None] = [None] * 6  # where each servo was last sent
        self._index = 0
        self._epoch = 0
        self._progress: dict[int, _Progress] = {}
        self._done: dict[int, None] = {}  # finished motion indices, oldest first
        self._superseded: dict[int, int] = {}  # motion index -> the motion that retargeted it
        self._failed: dict[int, MotionError] = {}  # motion index -> why it did not arrive
        if connect:
            self.connect()

    # The bus times its read wait with the arm's clock: keep them the same object.
    @property
    def clock(self) -> Clock:
        return self._clock

    @clock.setter
    def clock(self, value: Clock) -> None:
        self._clock = value
        if hasattr(self, "bus"):
            self.bus.clock = value

    # -- connection ---------------------------------------------------------------------------
    def connect(self) -> None:
        """Read every servo's angle; ``NotRespondingError`` if none answers."""
        angles = self.angles()
        if all(a is None for a in angles):
            raise NotRespondingError(
                f"{self.bus.describe}: no servo answered the read-back (is the arm powered?)")
        self._planned = list(angles)

    def close(self) -> None:
        self.bus.close()

    # -- queries ------------------------------------------------------------------------------
    def angles(self) -> tuple[float | None, ...]:
        """The six servo angles read back (deg), ``None`` for a servo that did not answer."""
        return tuple(self.bus.read_angle(i) for i in sv.SERVO_IDS)

    def info(self) -> ArmInfo:
        v = self.bus.version()
        return ArmInfo(model=self.model, name="Yahboom DOFBOT", serial="",
                       firmware="" if v is None else f"0.{v}", capabilities=self.capabilities)

    def pose(self) -> Pose:
        """Gripping point (mm, DOFBOT frame), wrist roll r (deg) and the six servo angles read
        back; ``NotRespondingError`` naming a servo that did not answer."""
        angles = []
        for i in sv.SERVO_IDS:
            a = self.bus.read_angle(i)
            if a is None:
                raise NotRespondingError(f"servo {i} did not answer the read-back")
            angles.append(a)
        tool = self.kin.forward(angles)
        return Pose(tool.x, tool.y, tool.z, tool.roll, tuple(angles))

    def alarms(self) -> list[Alarm]:
        """Always empty: the DOFBOT board reports no alarms."""
        return []

    def clear_alarms(self) -> None:
        """Nothing to clear (the board has no alarms)."""

    def check_target(self, x: float, y: float, z: float, r: float = 0.0, *,
                     pitch: float | None = None) -> tuple[float, ...]:
        """Servo angles s1..s5 (deg) reaching (x, y, z) mm with wrist roll ``r`` deg and the
        given ``pitch`` (deg below horizontal; None: the one closest to straight down), or
        ``UnreachableError`` saying why. Nothing is sent."""
        check_finite((x, y, z, r), ("x", "y", "z", "r"))
        near = [p if p is not None else 90.0 for p in self._planned[:5]]
        return self.kin.inverse(x, y, z, r, pitch=pitch, near=near).servos

    # -- commands -----------------------------------------------------------------------------
    def move_to(self, x: float, y: float, z: float, r: float = 0.0, *, mode: str = "movj",
                pitch: float | None = None) -> Motion:
        """Start a move of the gripping point to (x, y, z) mm in the DOFBOT frame, wrist roll
        ``r`` deg, wrist ``pitch`` deg below horizontal (None: closest to straight down).
        Only ``movj`` exists: the board interpolates each servo linearly."""
        if mode != "movj":
            if mode in ("movl", "jump"):
                raise NotSupportedError(
                    f"the DOFBOT moves servos directly: mode {mode!r} is not available (movj)")
            raise ValueError(f"unknown move mode {mode!r} (the DOFBOT has movj only)")
        arm = self.check_target(x, y, z, r, pitch=pitch)
        target = (*arm, self._gripper_planned())
        return self._six("move", target, (float(x), float(y), float(z), float(r)))

    def move_joints(self, joints: Sequence[float]) -> Motion:
        """Start a move to servo angles (deg): s1..s5, or s1..s6 with the gripper."""
        vals = list(joints)
        if len(vals) not in (5, 6):
            raise UnreachableError(
                f"the DOFBOT takes 5 or 6 servo angles (s1..s5 [s6]), got {len(vals)}",
                limit="joints")
        for i, v in enumerate(vals, start=1):
            sv.check_angle(i, v)
        target = [float(v) for v in vals]
        self.config.limits.check(target[:5])
        if len(target) == 5:
            target.append(self._gripper_planned())
        return self._six("joints", tuple(target), tuple(target))

    def home(self) -> Motion:
        """Move to ``config.home`` (default all servos at 90: the arm upright)."""
        return self._six("home", tuple(self.config.home), tuple(self.config.home))

    def gripper(self, action: str) -> Motion:
        """``open`` (30), ``close`` (grasp, 125) or ``off``/``release`` (90): the seed's angles,
        configurable. A close that stops on an object counts as done."""
        angles = {"open": self.config.gripper_open, "close": self.config.gripper_grasp,
                  "off": self.config.gripper_release, "release": self.config.gripper_release}
        if action not in angles:
            raise ValueError(f"unknown gripper action {action!r} (open, close, off or release)")
        return self.gripper_angle(angles[action], kind=f"grip-{action}")

    def gripper_angle(self, angle: float, *, kind: str = "grip") -> Motion:
        """Start servo 6 (the gripper) towards ``angle`` degrees."""
        a = sv.check_angle(GRIPPER, angle)
        start = self._planned[GRIPPER - 1]
        travel = abs(a - start) if start is not None else 180.0
        ms = max(int(self.config.gripper_ms), self._time_ms(travel))
        self._write(kind, [GRIPPER], lambda: self.bus.write_angle(GRIPPER, a, ms))
        self._planned[GRIPPER - 1] = a
        return self._start(kind, (a,), {GRIPPER: a}, ms, {GRIPPER: start},
                           stall_ok=frozenset({GRIPPER}), sent={GRIPPER: a})

    def suction(self, on: bool) -> Motion:
        raise NotSupportedError("the DOFBOT has no suction cup (use the gripper: grip open|close)")

    def buzzer(self, seconds: float) -> None:
        """Beep for ``seconds`` (rounded to 100 ms, at most 5 s; 0 switches it off; negative or
        longer: ``ValueError``). Returns at once: the board times the beep."""
        self.bus.buzzer(b.buzzer_code(seconds))

    def buzzer_on(self) -> None:
        """A continuous tone until ``buzzer(0)``."""
        self.bus.buzzer(b.BUZZER_CONTINUOUS)

    def torque(self, on: bool) -> None:
        """Servo holding torque on or off (off: the arm can be moved by hand; the next move then
        reads the servos again to time its travel)."""
        self.bus.torque(bool(on))
        self._planned = [None] * 6

    def rgb(self, red: int, green: int, blue: int) -> None:
        """Set the board's RGB LED (0..255 each)."""
        self.bus.rgb(red, green, blue)

    def stop(self) -> None:
        """Hold every servo where it is read to be; motions started before are cancelled,
        except those whose time was over and whose servos the read-back finds arrived."""
        running, self._progress = self._progress, {}
        self._epoch += 1
        now = self.angles()
        tol, t = self.config.arrival_tol_deg, self.clock.now()
        for index, prog in running.items():
            if (prog.end <= t and all(now[s - 1] is not None
                                      and abs(now[s - 1] - a) <= tol
                                      for s, a in prog.targets.items())):
                self._finish_index(index)
        hold = [a if a is not None else p for a, p in zip(now, self._planned)]
        if any(a is None for a in hold):
            missing = [i for i, a in enumerate(hold, start=1) if a is None]
            raise NotRespondingError(
                f"stop: servo(s) {', '.join(map(str, missing))} did not answer; not held")
        hold = [min(max(a, 0.0), sv.spec(i).span_deg) for i, a in enumerate(hold, start=1)]
        self.bus.write_angles(hold, self.config.min_move_ms)
        self._planned = list(hold)

    # -- motion plumbing ----------------------------------------------------------------------
    def _gripper_planned(self) -> float:
        g = self._planned[GRIPPER - 1]
        if g is None:
            g = self.bus.read_angle(GRIPPER)
            if g is None:
                raise NotRespondingError("servo 6 (gripper) did not answer the read-back")
            g = min(max(g, 0.0), 180.0)
        return g

    def _time_ms(self, travel_deg: float) -> int:
        ms = math.ceil(travel_deg / self.config.speed_dps * 1000.0)
        return int(min(b.MAX_TIME_MS, max(self.config.min_move_ms, ms)))

    def _six(self, kind: str, target: tuple[float, ...], shown: tuple[float, ...]) -> Motion:
        raws = sv.angles_to_raw(target)  # every range checked before anything is sent
        if any(p is None for p in self._planned):
            self._planned = [p if p is not None else a
                             for p, a in zip(self._planned, self.angles())]
        travel = max(abs(t - p) if p is not None else 180.0
                     for t, p in zip(target, self._planned))
        ms = self._time_ms(travel)
        before = list(self._planned)
        self._write(kind, list(sv.SERVO_IDS), lambda: self.bus.write_six(raws, ms))
        self._planned = list(target)
        tol = self.config.arrival_tol_deg
        check = {i: a for i, a in enumerate(target, start=1)
                 if i != GRIPPER or before[GRIPPER - 1] is None
                 or abs(a - before[GRIPPER - 1]) > tol}
        return self._start(kind, shown, check, ms, dict(enumerate(before, start=1)),
                           stall_ok=frozenset({GRIPPER}) if GRIPPER in check else frozenset(),
                           sent=dict(enumerate(target, start=1)))

    def _write(self, kind: str, servos: Sequence[int], send) -> None:
        """Run the bus write ``send``; a failure is a ``MotionError`` saying how far it got (the
        servos it addressed are then where the next move reads them to be)."""
        try:
            send()
        except MotionError:
            for sid in servos:
                self._planned[sid - 1] = None
            raise
        except NotRespondingError as exc:
            for sid in servos:
                self._planned[sid - 1] = None
            raise MotionLinkLost(f"{kind}: the write to the board failed, it may have reached "
                                 f"it ({exc})") from None

    def _start(self, kind: str, shown: tuple[float, ...], check: dict[int, float], ms: int,
               start: dict[int, float | None], stall_ok: frozenset[int],
               sent: dict[int, float]) -> Motion:
        """A new motion checking the servos in ``check``; the unfinished motions that the
        servo targets ``sent`` send elsewhere are superseded by it."""
        self._index += 1
        now = self.clock.now()
        motion = Motion(kind, self._index, tuple(float(v) for v in shown), now,
                        ms / 1000.0, self._epoch)
        tol = self.config.arrival_tol_deg
        for index, prog in list(self._progress.items()):
            if any(s in sent and abs(sent[s] - a) > tol for s, a in prog.targets.items()):
                del self._progress[index]
                self._superseded[index] = motion.index
                while len(self._superseded) > 256:
                    del self._superseded[next(iter(self._superseded))]
        self._progress[motion.index] = _Progress(dict(check), set(check), start, stall_ok,
                                                 end=now + ms / 1000.0)
        return motion

    def _finish(self, motion: Motion) -> None:
        self._finish_index(motion.index)

    def _finish_index(self, index: int) -> None:
        self._progress.pop(index, None)
        self._done[index] = None
        while len(self._done) > 256:
            del self._done[next(iter(self._done))]

    # -- completion ---------------------------------------------------------------------------
    def is_done(self, motion: Motion) -> bool:
        """Non-blocking: False before the expected end; then one read-back of each servo still
        to arrive. Once ``arrival_timeout_s`` has passed after the expected end, naming them:
        ``ServosDidNotMove`` (none left its start: not executed) or ``ServosOffTarget``
        (uncertain), both ``MotionTimeout``s, and the same again if asked again;
        ``MotionInterrupted`` for a motion cancelled by ``stop`` or superseded by a later one;
        ``MotionLinkLost`` while the board does not answer the read-back."""
        if motion.index in self._done:
            return True
        if motion.index in self._failed:
            raise self._failed[motion.index]
        later = self._superseded.get(motion.index)
        if later is not None:
            raise MotionInterrupted(
                f"{motion.kind} (motion {motion.index}) was superseded by motion {later}: the "
                "DOFBOT has no queue, a new command retargets the servos it addresses")
        if motion.epoch != self._epoch:
            raise MotionInterrupted(
                f"{motion.kind} (motion {motion.index}) was cancelled by stop()")
        prog = self._progress.get(motion.index)
        if prog is None:
            raise ArmError(f"{motion.kind} (motion {motion.index}) is unknown to this arm")
        end = motion.started + motion.expected_s
        if self.clock.now() < end:
            return False
        tol = self.config.arrival_tol_deg
        for sid in sorted(prog.pending):
            try:
                a = self.bus.read_angle(sid)
            except MotionError:
                raise
            except NotRespondingError as exc:  # asked again later, it may answer
                raise MotionLinkLost(f"{motion.kind} (motion {motion.index}): the board stopped "
                                     f"answering the read-back after the motion was sent "
                                     f"({exc})") from None
            t = self.clock.now()
            prev = prog.last.get(sid)
            if a is not None and abs(a - prog.targets[sid]) <= tol:
                prog.pending.discard(sid)
            elif (a is not None and prev is not None and sid in prog.stall_ok
                  and abs(a - prev) <= self.config.gripper_stall_deg
                  and t - prog.last_t[sid] >= self.config.poll_s / 2
                  and self._moved(prog.start.get(sid), a, prog.targets[sid])):
                prog.pending.discard(sid)  # moved, then stopped short: the jaws hold something
            prog.last[sid], prog.last_t[sid] = a, t
        if not prog.pending:
            self._finish(motion)
            return True
        if self.clock.now() > end + self.config.arrival_timeout_s:
            self._progress.pop(motion.index, None)
            for sid in prog.pending:  # not where it was sent: the next move reads it again
                self._planned[sid - 1] = None
            why = (f"did not arrive within {self.config.arrival_timeout_s:.2f} s of its "
                   f"expected {motion.expected_s:.2f} s")
            if self._did_not_move(prog):
                exc: MotionError = ServosDidNotMove(
                    self._late(motion, prog, why) + "; no servo left its start: the write was "
                    "lost or the servos are stuck")
            else:
                exc = ServosOffTarget(self._late(motion, prog, why))
            self._failed[motion.index] = exc  # asked again: the same answer, never done
            while len(self._failed) > 256:
                del self._failed[next(iter(self._failed))]
            raise exc
        return False

    def _did_not_move(self, prog: _Progress) -> bool:
        """Every servo that had to move is still pending and reads back at its start."""
        tol = self.config.arrival_tol_deg
        for sid, target in prog.targets.items():
            start = prog.start.get(sid)
            if start is None:
                return False
            if abs(target - start) <= tol:
                continue
            last = prog.last.get(sid)
            if sid not in prog.pending or last is None or abs(last - start) > tol:
                return False
        return True

    def _moved(self, start: float | None, now: float, target: float) -> bool:
        """True when a servo has left ``start`` towards ``target`` by more than the tolerance
        (a gripper that never moved is stuck, not holding something)."""
        if start is None:
            return True
        return (now - start) * (1 if target >= start else -1) > self.config.arrival_tol_deg

    def _late(self, motion: Motion, prog: _Progress, why: str) -> str:
        parts = []
        for sid in sorted(prog.pending):
            if sid not in prog.last:
                where = "was not read back yet"
            elif prog.last[sid] is None:
                where = "did not answer the read-back"
            else:
                where = f"reads {prog.last[sid]:.1f} deg"
            parts.append(f"servo {sid} {where}, commanded {prog.targets[sid]:.1f} deg")
        return (f"{motion.kind} (motion {motion.index}) {why}: " + "; ".join(parts)
                + f" (tolerance {self.config.arrival_tol_deg:g} deg)")

    def wait(self, motion: Motion, timeout: float | None = None,
             poll_s: float | None = None) -> None:
        """Block on the clock until ``motion`` is done: sleep through its expected time, then
        poll ``is_done``. ``MotionTimeout`` names the servo(s) that did not arrive, at the
        arrival timeout or at ``timeout`` seconds (if given), whichever comes first."""
        poll = self.config.poll_s if poll_s is None else poll_s
        start = self.clock.now()
        deadline = None if timeout is None else start + timeout
        end = motion.started + motion.expected_s
        if start < end:
            self.clock.sleep(end - start if deadline is None else min(end, deadline) - start)
        while not self.is_done(motion):
            now = self.clock.now()
            if deadline is not None and now >= deadline:
                raise MotionTimeout(self._late(motion, self._progress[motion.index],
                                               f"did not finish within the {timeout:g} s timeout"))
            self.clock.sleep(poll if deadline is None else max(0.0, min(poll, deadline - now)))


# ---------------------------------------------------------------------------------------------
# URI factories
# ---------------------------------------------------------------------------------------------
def _driver_options(uri: DeviceUri, extra: dict, model: str
                    ) -> tuple[DofbotConfig, dict, dict[str, str]]:
    spec = {"speed": float, "tol": float, "arrive": float, "open": float, "grasp": float,
            "release": float, "model": str, **extra}
    known, rest = uri.pop_options(spec)
    kw = {"model": model}
    for key, name in (("speed", "speed_dps"), ("tol", "arrival_tol_deg"),
                      ("arrive", "arrival_timeout_s"), ("open", "gripper_open"),
                      ("grasp", "gripper_grasp"), ("release", "gripper_release"),
                      ("model", "model")):
        if key in known:
            kw[name] = known.pop(key)
    try:
        cfg = DofbotConfig(**kw)
    except (ValueError, UnreachableError) as exc:
        raise UriError(f"{uri.raw}: {exc}") from None
    return cfg, known, rest


def _int_auto(text: str) -> int:
    return int(text, 0)


def open_i2c(uri: DeviceUri) -> DofbotArm:
    """``dofbot+i2c:///dev/i2c-7?addr=0x15&speed=90&tol=2&arrive=1.5&open=30&grasp=125&release=90``.

    The target is the bus device path or number (default ``/dev/i2c-7``, the Jetson Orin's; the
    Jetson Nano's is ``/dev/i2c-1``). Needs smbus2 (``pip install 'armsm[i2c]'``)."""
    cfg, known, rest = _driver_options(uri, {"addr": _int_auto}, "dofbot-pro")
    if rest:
        raise UriError(f"{uri.raw}: unknown option(s) {', '.join(sorted(rest))} (allowed: addr, "
                       "speed, tol, arrive, open, grasp, release, model)")
    device: str | int = uri.target or "/dev/i2c-7"
    if isinstance(device, str) and device.isdigit():
        device = int(device)
    address = known.get("addr", b.DEFAULT_ADDRESS)
    if not 0x03 <= address <= 0x77:
        raise UriError(f"{uri.raw}: addr must be a 7-bit I2C address, got 0x{address:02X}")
    smbus = b.open_smbus(device)
    bus = b.I2CBus(smbus, address, name=str(device))
    return DofbotArm(bus, cfg, connect=False)


def open_serial(uri: DeviceUri) -> DofbotArm:
    """``dofbot+serial:///dev/ttyUSB0?baud=115200&timeout=0.2&retries=2&speed=90...`` (DOFBOT SE).

    The target may be any pyserial URL (``dofbot+serial://socket://host:port``); options the
    driver does not know are handed to that URL."""
    cfg, known, rest = _driver_options(uri, {"baud": int, "timeout": float, "retries": int},
                                       "dofbot-se")
    target = serial_target(uri, rest, "dofbot+serial:///dev/ttyUSB0")
    timeout = known.get("timeout", 0.2)
    retries = known.get("retries", 2)
    if not timeout > 0 or retries < 0:
        raise UriError(f"{uri.raw}: timeout must be > 0 and retries >= 0")
    port = b.open_serial_port(target, baudrate=known.get("baud", 115200))
    bus = b.SerialBus(port, timeout=timeout, retries=retries, name=target)
    return DofbotArm(bus, cfg, connect=False)
