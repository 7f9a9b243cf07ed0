"""Errors raised by the hardware layer.

Every error a backend raises is one of these, so a caller (the state machines, the CLI) can tell
"the arm refused", "the arm is not answering" and "the bytes were wrong" apart without knowing which
backend is underneath.
"""

from __future__ import annotations

from collections.abc import Sequence


class HalError(Exception):
    """Base class of every error raised by ``hal``."""


class UriError(HalError, ValueError):
    """A device URI that cannot be parsed, names an unknown scheme, or has a bad option."""


class ArmError(HalError):
    """Something went wrong talking to, or commanding, an arm."""


class ProtocolError(ArmError):
    """Bytes on the wire that do not form a valid frame or reply (bad checksum, bad length...)."""


class NotRespondingError(ArmError):
    """The device did not answer within the timeout, after every allowed retry."""


class UnreachableError(ArmError, ValueError):
    """A target outside the arm's workspace or joint limits; nothing was sent to the arm.

    ``limit`` names the limit that is broken (for example ``"J2 max 90.0 deg"`` or ``"reach"``).
    """

    def __init__(self, message: str, *, limit: str = "") -> None:
        super().__init__(message)
        self.limit = limit


class AlarmError(ArmError):
    """The arm reports one or more active alarms; ``alarms`` holds them."""

    def __init__(self, alarms: Sequence[object], message: str | None = None) -> None:
        self.alarms = list(alarms)
        if message is None:
            names = ", ".join(str(a) for a in self.alarms) or "unknown alarm"
            message = f"arm alarm active: {names}"
        super().__init__(message)


class MotionTimeout(ArmError):
    """A motion did not finish within its timeout."""


class CommandUncertainError(ArmError):
    """The driver could not find out whether the arm accepted a queued command.

    Raised instead of guessing: resending could run a motion twice, not resending could silently
    drop it. The arm's queue is stopped when this is raised.
    """


class NotSupportedError(ArmError):
    """The arm has no such feature (for example a suction cup on a DOFBOT, a buzzer on a Dobot)."""
