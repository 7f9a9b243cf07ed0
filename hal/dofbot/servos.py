"""DOFBOT servo angles (degrees, as the vendor's Arm_Lib uses them) and the board's raw positions.

Mapping (``shared/reference/dofbot.md``, Arm_Lib)::

    servos 1 and 6   raw = int(2200 * a / 180 + 900)            a in [0, 180] deg
    servos 2, 3, 4   raw = int(2200 * (180 - a) / 180 + 900)    a in [0, 180] deg (mounted reversed)
    servo 5          raw = int(3320 * a / 270 + 380)            a in [0, 270] deg

Raw positions go on the wire big-endian. The vendor checks only the upper bound of each range;
here both bounds are checked, and a refused angle raises ``UnreachableError`` naming the servo and
its range before anything is written. Reading back, raw 0 means "the servo did not answer":
``raw_to_angle`` returns ``None`` for it (``raw_to_angle_strict`` raises instead).

Joint angles of the URDF chain are ``q_i = servo_i - 90`` degrees (servo 5: q5 in [-90, 180]).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from hal.errors import NotRespondingError, ProtocolError, UnreachableError

SERVO_IDS = (1, 2, 3, 4, 5, 6)
READBACK_SLACK_DEG = 5.0  #: read-back values this far outside a range are still accepted


@dataclass(frozen=True)
class ServoSpec:
    """One servo: its id, angle span (deg), raw value at 0 deg, raw counts over the span."""

    id: int
    span_deg: float
    raw_zero: int
    raw_counts: int
    reversed: bool = False

    @property
    def raw_range(self) -> tuple[int, int]:
        return self.raw_zero, self.raw_zero + self.raw_counts


SPECS: dict[int, ServoSpec] = {
    1: ServoSpec(1, 180.0, 900, 2200),
    2: ServoSpec(2, 180.0, 900, 2200, reversed=True),
    3: ServoSpec(3, 180.0, 900, 2200, reversed=True),
    4: ServoSpec(4, 180.0, 900, 2200, reversed=True),
    5: ServoSpec(5, 270.0, 380, 3320),
    6: ServoSpec(6, 180.0, 900, 2200),
}


def spec(servo_id: int) -> ServoSpec:
    """The spec of servo 1..6; ``ValueError`` for any other id."""
    try:
        return SPECS[int(servo_id)]
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"servo id must be 1..6, got {servo_id!r}") from None


def angle_range(servo_id: int) -> tuple[float, float]:
    """(min, max) angle of a servo in degrees: (0, 180), servo 5 (0, 270)."""
    return 0.0, spec(servo_id).span_deg


def check_angle(servo_id: int, angle: float) -> float:
    """``angle`` (deg) as a float if servo ``servo_id`` can take it, else ``UnreachableError``.

    ``limit`` on the error is ``"servo N min 0 deg"`` / ``"servo N max 180 deg"`` or
    ``"servo N finite"``.
    """
    s = spec(servo_id)
    try:
        a = float(angle)
    except (TypeError, ValueError):
        a = math.nan
    if not math.isfinite(a):
        raise UnreachableError(f"servo {s.id} angle {angle!r} is not a finite number",
                               limit=f"servo {s.id} finite")
    if a < 0.0:
        raise UnreachableError(
            f"servo {s.id} angle {a:g} deg is below its range 0..{s.span_deg:g} deg",
            limit=f"servo {s.id} min 0 deg")
    if a > s.span_deg:
        raise UnreachableError(
            f"servo {s.id} angle {a:g} deg is above its range 0..{s.span_deg:g} deg",
            limit=f"servo {s.id} max {s.span_deg:g} deg")
    return a


def angle_to_raw(servo_id: int, angle: float) -> int:
    """Raw position for ``angle`` degrees, exactly as Arm_Lib computes it (truncating ``int``)."""
    s = spec(servo_id)
    a = check_angle(servo_id, angle)
    if s.reversed:
        a = 180.0 - a
    return int(s.raw_counts * a / s.span_deg + s.raw_zero)


def angles_to_raw(angles: Sequence[float]) -> tuple[int, ...]:
    """Raw positions for the six servo angles (deg); every angle is checked before any is mapped,
    so a refusal means nothing is sent."""
    vals = list(angles)
    if len(vals) != 6:
        raise UnreachableError(f"expected 6 servo angles, got {len(vals)}", limit="input")
    checked = [check_angle(i, a) for i, a in zip(SERVO_IDS, vals)]
    return tuple(angle_to_raw(i, a) for i, a in zip(SERVO_IDS, checked))


def raw_to_angle(servo_id: int, raw: int) -> float | None:
    """Angle in degrees for a raw read-back value; ``None`` when raw is 0 (no answer).

    Values up to ``READBACK_SLACK_DEG`` outside the servo's range are returned as they are (a
    servo can sit a little past its end stop); values further out raise ``ProtocolError``.
    """
    s = spec(servo_id)
    raw = int(raw)
    if raw == 0:
        return None
    a = (raw - s.raw_zero) * s.span_deg / s.raw_counts
    if s.reversed:
        a = 180.0 - a
    if not -READBACK_SLACK_DEG <= a <= s.span_deg + READBACK_SLACK_DEG:
        lo, hi = s.raw_range
        raise ProtocolError(
            f"servo {s.id} read back raw {raw}, outside its range {lo}..{hi} ({a:.1f} deg)")
    return a


def raw_to_angle_strict(servo_id: int, raw: int) -> float:
    """Like ``raw_to_angle`` but raw 0 raises ``NotRespondingError`` naming the servo."""
    a = raw_to_angle(servo_id, raw)
    if a is None:
        raise NotRespondingError(f"servo {servo_id} did not answer the read-back (raw 0)")
    return a


def resolution_deg(servo_id: int) -> float:
    """Degrees per raw count (0.082 deg for servos 1-4 and 6, 0.081 deg for servo 5)."""
    s = spec(servo_id)
    return s.span_deg / s.raw_counts
