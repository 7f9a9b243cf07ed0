"""The ``Arm`` interface every arm backend implements, and the values it exchanges.

Frames and units (see ``shared/reference/frames.md``): Cartesian positions are millimetres in the
arm frame (Dobot: x forward, y left, z up, origin at the shoulder), angles are degrees. ``r`` is the
end-effector rotation about z (Dobot: j1 + j4).

Motions never block: ``move_to``, ``move_joints``, ``home``, ``gripper`` and ``suction`` start a
command and return a ``Motion`` at once; ``is_done(motion)`` polls (one call per camera frame in a
state machine) and ``wait(motion)`` blocks on the arm's clock for scripts and the CLI.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from hal.clock import Clock, SystemClock
from hal.errors import AlarmError, MotionTimeout, NotSupportedError, UnreachableError

MOVE_MODES = ("movj", "movl", "jump")
GRIP_ACTIONS = ("open", "close", "off")


@dataclass(frozen=True)
class Pose:
    """Where the arm is: tool point (mm, arm frame), tool rotation r and joint angles (deg)."""

    x: float
    y: float
    z: float
    r: float
    joints: tuple[float, ...] = ()

    def as_dict(self) -> dict:
        return {"x": self.x, "y": self.y, "z": self.z, "r": self.r, "joints": list(self.joints)}


@dataclass(frozen=True)
class Alarm:
    """One active alarm: its numeric code (8 x byte index + bit index on a Dobot) and its name."""

    code: int
    name: str

    def __str__(self) -> str:
        return f"0x{self.code:02X} {self.name}"


@dataclass(frozen=True)
class ArmInfo:
    """What the arm says about itself, and what it can do (``capabilities``)."""

    model: str
    name: str = ""
    serial: str = ""
    firmware: str = ""
    capabilities: frozenset[str] = field(default_factory=frozenset)

    def as_dict(self) -> dict:
        return {
            "model": self.model,
            "name": self.name,
            "serial": self.serial,
            "firmware": self.firmware,
            "capabilities": sorted(self.capabilities),
        }


@dataclass
class Motion:
    """A command the arm has accepted and may still be executing.

    ``index`` is the arm's queue index (Dobot) or a backend's own counter; ``expected_s`` the
    backend's estimate of the motion time in seconds (0 when it has none); ``started`` the clock
    time at which it was sent; ``epoch`` counts the backend's ``stop()`` calls before it was sent
    (a stop cancels the motions of earlier epochs that had not finished).
    """

    kind: str
    index: int
    target: tuple[float, ...] = ()
    started: float = 0.0
    expected_s: float = 0.0
    epoch: int = 0

    def as_dict(self) -> dict:
        return {"kind": self.kind, "index": self.index, "target": list(self.target)}


def check_finite(values: Sequence[float], names: Sequence[str]) -> None:
    """Raise ``UnreachableError`` if any value is NaN or infinite (or not a number at all)."""
    for name, v in zip(names, values):
        try:
            ok = math.isfinite(float(v))
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise UnreachableError(f"{name} = {v!r} is not a finite number", limit=f"{name} finite")


class Arm(ABC):
    """Abstract arm. Backends implement the ``_``-free abstract methods below.

    ``capabilities`` holds the optional features: ``"gripper"``, ``"suction"``, ``"buzzer"``,
    ``"home"``, ``"gripper-angle"`` (a servo gripper set to an angle), ``"movl"`` and ``"jump"``
    (``move_to`` modes besides ``movj``, which every arm has). Calling a missing one raises
    ``NotSupportedError`` and sends nothing. ``"queue"``: motions run one after another in the
    order sent; without it a new motion retargets the arm at once, and an unfinished motion it
    sends a joint of elsewhere is superseded (``is_done`` raises ``ArmError``).

    ``model`` names the arm (``info().model``): ``dobot-magician``, ``dofbot-pro``,
    ``dofbot-se``, ``fake-magician``, ``fake-dofbot``, ``sim-magician``.
    ``tests/test_arm_contract.py`` runs one suite of tests against every backend: a new backend
    should pass it.
    """

    model: str = "arm"
    capabilities: frozenset[str] = frozenset()
    #: the arm's kinematic model (forward/inverse kinematics and joint limits in this arm's
    #: frame and units: ``hal.dobot.kinematics.MagicianKinematics``,
    #: ``hal.dofbot.kinematics.DofbotKinematics``), or None when the backend has none
    kin: Any = None

    def __init__(self, clock: Clock | None = None) -> None:
        self.clock: Clock = clock or SystemClock()

    # -- queries --------------------------------------------------------------------------------
    @abstractmethod
    def info(self) -> ArmInfo:
        """Model, name, serial number, firmware version and capabilities."""

    @abstractmethod
    def pose(self) -> Pose:
        """Current tool pose and joint angles."""

    def joints(self) -> tuple[float, ...]:
        """Current joint angles in degrees."""
        return self.pose().joints

    @abstractmethod
    def alarms(self) -> list[Alarm]:
        """Active alarms (empty when none)."""

    @abstractmethod
    def clear_alarms(self) -> None:
        """Clear every alarm the arm allows to be cleared."""

    # -- checks ---------------------------------------------------------------------------------
    @abstractmethod
    def check_target(self, x: float, y: float, z: float, r: float = 0.0) -> tuple[float, ...]:
        """Joint angles (deg) that reach the Cartesian target, or ``UnreachableError``.

        Called by ``move_to`` before anything is sent; public so callers (planners, the CLI) can
        check a plan before running it.
        """

    def check_move(self, start: Sequence[float], target: Sequence[float], mode: str) -> None:
        """``UnreachableError`` unless a ``move_to(*target, mode=mode)`` starting at the
        Cartesian pose ``start`` (x, y, z, r) stays inside the workspace all the way — what
        ``move_to`` checks before anything is sent (here: the target only; arms that know their
        paths check them)."""
        self.check_target(*target)

    # -- commands (non-blocking) ----------------------------------------------------------------
    @abstractmethod
    def move_to(
        self, x: float, y: float, z: float, r: float = 0.0, *, mode: str = "movj"
    ) -> Motion:
        """Start a Cartesian move (mm, deg). ``mode``: ``movj`` (joint-interpolated), ``movl``
        (straight line) or ``jump`` (lift, traverse, lower)."""

    @abstractmethod
    def move_joints(self, joints: Sequence[float]) -> Motion:
        """Start a joint move to the given angles (deg)."""

    def home(self) -> Motion:
        """Start the homing procedure."""
        raise NotSupportedError(f"{self.model} has no homing command")

    def gripper(self, action: str) -> Motion:
        """``open``, ``close`` or ``off`` (release the actuator)."""
        raise NotSupportedError(f"{self.model} has no gripper")

    def gripper_angle(self, angle: float) -> Motion:
        """Set a servo gripper to ``angle`` degrees (capability ``"gripper-angle"``)."""
        raise NotSupportedError(f"{self.model} has no gripper that takes an angle")

    def suction(self, on: bool) -> Motion:
        """Switch the suction cup on or off."""
        raise NotSupportedError(f"{self.model} has no suction cup")

    def buzzer(self, seconds: float) -> None:
        """Sound the buzzer for ``seconds``."""
        raise NotSupportedError(f"{self.model} has no buzzer")

    @abstractmethod
    def stop(self) -> None:
        """Halt now: stop the current motion and drop every queued command."""

    # -- completion -----------------------------------------------------------------------------
    @abstractmethod
    def is_done(self, motion: Motion) -> bool:
        """True once ``motion`` has finished. Raises ``AlarmError`` if an alarm is active."""

    def wait(self, motion: Motion, timeout: float | None = None, poll_s: float = 0.02) -> None:
        """Block (on ``self.clock``) until ``motion`` is done.

        ``timeout`` defaults to twice the expected time plus 5 s. Raises ``MotionTimeout`` naming
        the motion, or ``AlarmError`` naming the alarm that fired while waiting.
        """
        if timeout is None:
            timeout = 2.0 * motion.expected_s + 5.0
        deadline = self.clock.now() + timeout
        while not self.is_done(motion):
            if self.clock.now() >= deadline:
                raise MotionTimeout(
                    f"{motion.kind} (queue index {motion.index}) did not finish "
                    f"within {timeout:.1f} s"
                )
            self.clock.sleep(poll_s)

    def raise_if_alarm(self) -> None:
        """Raise ``AlarmError`` if any alarm is active."""
        active = self.alarms()
        if active:
            raise AlarmError(active)

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the link. Safe to call twice."""

    def __enter__(self) -> Arm:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
