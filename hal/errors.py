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


#: how far a failed motion got (``MotionError.sent``)
NOT_SENT = "not sent"
NOT_EXECUTED = "sent, not executed"
UNCERTAIN = "uncertain"


class MotionError(ArmError):
    """A motion the arm did not (or not surely) execute: never reported as done.

    ``sent`` says how far it got: ``"not sent"`` (nothing reached the arm), ``"sent, not
    executed"`` (the arm had it, but it did not run to its end: dropped from the queue, stopped,
    or lost in a restart; it will not run later), ``"uncertain"`` (it may or may not have run:
    look at the arm before going on). The message ends with it.
    """

    sent: str = UNCERTAIN

    def __init__(self, message: str, *, sent: str | None = None) -> None:
        if sent is not None:
            self.sent = sent
        self.reason = message
        super().__init__(f"{message} [{self.sent}]")


class MotionNotSent(MotionError, NotRespondingError):
    """The arm did not answer, and the driver knows the motion never reached it (for example:
    every attempt to queue it was lost on the way)."""

    sent = NOT_SENT


class MotionNotExecuted(MotionError):
    """The arm had the motion but did not run it (a queue clear by another client or a stop
    dropped it before it started); it will not run later."""

    sent = NOT_EXECUTED


class MotionInterrupted(MotionNotExecuted):
    """The motion started but was stopped short of its target (an external stop); the arm is
    somewhere between its start and its target, and the motion will not resume."""


class MotionUncertain(MotionError):
    """The driver cannot tell whether the motion ran (another client's commands ran in
    between, the arm ended away from the target, the link died after sending...)."""

    sent = UNCERTAIN


class DeviceRestarted(MotionError):
    """The arm restarted (power cycle, reset) while the motion was pending: the restart emptied
    its queue, so the motion will not run later; ``sent`` says whether it may have run before.
    The driver has re-configured the arm (queue running, tool, speeds) by the time this is
    raised, so the next motion can be sent."""


class MotionLinkLost(MotionUncertain, NotRespondingError):
    """The arm stopped answering after the motion was sent: it may be running, done or
    dropped."""


class CommandUncertainError(MotionUncertain):
    """The driver could not find out whether the arm accepted a queued command.

    Raised instead of guessing: resending could run a motion twice, not resending could silently
    drop it. The arm's queue is stopped when this is raised.
    """


class NotSupportedError(ArmError):
    """The arm has no such feature (for example a suction cup on a DOFBOT, a buzzer on a Dobot)."""
