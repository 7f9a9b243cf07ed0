"""Visual servoing for the DOFBOT track-and-grasp: a PID on pixel error and the mapping from the
two PID outputs to servo angles (seed 000, ``Dofbot_Track.XY_track``).

Pure: numbers in, numbers out; no clock, no I/O. Units: errors in pixels (image u right, v down),
time steps in seconds, servo angles in degrees as the vendor writes them.

The vendor runs two positional PIDs (Kp 0.25, Ki 0.1, Kd 0.05 per *frame*) on the pixel error,
each followed by a first-order filter, and maps the outputs to absolute servo angles:
x error -> servo 1 (90 + out / 10); y error -> servos 2-4 coupled (s = 45 + out / 10;
servo 2 = 120 + s, servo 3 = s / 4.5, servo 4 = s / 3). Here the same structure is anchored at
the posture where tracking started (``JointMapping.joints(anchor, out_x, out_y)``): the PID output
times ``out_scale`` is the change from the anchor, so the arm starts where it is, not at the
vendor's fixed bases. Gains are per second (``PidGains.per_frame`` converts the vendor's
per-frame numbers at a frame rate), so a dropped frame does not change the loop gain.

The vendor PID is in effect an integral controller (~0.3 deg/s per px): slow (time constant
~0.4 s) and it trails a moving tag by v / Ki. ``image_jacobian`` + ``centring_step`` are the
faster law the machine uses by default: the pixel error of the located tag point is turned into
the servo change that centres it (first order, from the numerical image Jacobian at the joints
the arm has now), rate-limited per command; the servos' own motion time then does the
smoothing (``armsm.visualservo`` runs it for the track machine).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class PidGains:
    """PID gains and limits. ``kp`` (out/px), ``ki`` (out/(px s)), ``kd`` (out s/px);
    ``out_limit``: |output| is clamped to this (out units); ``integral_limit``: |ki * integral|
    is clamped to this (anti-windup by clamping; None: ``out_limit``); ``filter_s``: time constant
    of the first-order output filter (0: no filter); ``deadband_px``: |error| at or below this
    counts as 0 (the seed calls the tracker only when off-centre by more than its tolerance)."""

    kp: float = 0.25
    ki: float = 3.0
    kd: float = 0.05 / 30.0
    out_limit: float = 900.0
    integral_limit: float | None = None
    filter_s: float = 1.0 / 30.0
    deadband_px: float = 0.0

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "out_limit", "filter_s", "deadband_px"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        if self.integral_limit is not None and not self.integral_limit >= 0:
            raise ValueError(f"integral_limit must be >= 0, got {self.integral_limit!r}")

    @classmethod
    def per_frame(cls, kp: float, ki: float, kd: float, fps: float, **kw) -> PidGains:
        """Gains from a per-frame discrete PID (the vendor's: I += e, D = e - e_prev) at
        ``fps``: ki per second = ki * fps, kd = kd / fps."""
        return cls(kp=kp, ki=ki * fps, kd=kd / fps, **kw)


class Pid:
    """A positional PID with clamping anti-windup and a first-order output filter.

    ``update(error, dt)`` returns the filtered output. The integral stops growing while the
    output is saturated in the error's direction (and its contribution is clamped to
    ``integral_limit``); the derivative is taken on the error (first update: 0)."""

    def __init__(self, gains: PidGains) -> None:
        self.gains = gains
        self.reset()

    def reset(self, output: float = 0.0) -> None:
        """Forget the history; the (integral) output starts at ``output``."""
        g = self.gains
        self.integral = output / g.ki if g.ki > 0 else 0.0
        self.prev_error: float | None = None
        self.output = float(output)
        self.raw = float(output)

    def update(self, error: float, dt: float) -> float:
        g = self.gains
        if not math.isfinite(error):
            raise ValueError(f"error must be finite, got {error!r}")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be finite and > 0 s, got {dt!r}")
        e = 0.0 if abs(error) <= g.deadband_px else error
        d = 0.0 if self.prev_error is None else (e - self.prev_error) / dt
        self.prev_error = e
        ilim = g.out_limit if g.integral_limit is None else g.integral_limit
        trial = self.integral + e * dt
        i_term = g.ki * trial
        if abs(i_term) > ilim:
            trial = math.copysign(ilim / g.ki, trial) if g.ki > 0 else 0.0
            i_term = g.ki * trial
        raw = g.kp * e + i_term + g.kd * d
        if abs(raw) > g.out_limit and raw * e > 0:
            # saturated in the error's direction: do not integrate further (anti-windup)
            i_term = g.ki * self.integral
            raw = g.kp * e + i_term + g.kd * d
        else:
            self.integral = trial
        self.raw = max(-g.out_limit, min(g.out_limit, raw))
        if g.filter_s > 0:
            a = dt / (g.filter_s + dt)
            self.output += a * (self.raw - self.output)
        else:
            self.output = self.raw
        return self.output


@dataclass(frozen=True)
class JointMapping:
    """PID outputs -> servo angles, as the vendor couples them, relative to an anchor posture.

    ``out_scale``: degrees per output unit (the vendor's "/ 10"); ``sign_x``/``sign_y``: +1 or
    -1 so that a positive pixel error moves the tag towards the image centre (depends on the
    camera mounting; with the seed's kinematics and hand-eye transform both are -1, found in the
    simulator); the y output moves servos 2, 3 and 4 by s, s / ``servo3_div`` and
    s / ``servo4_div`` (R: servo3 = s / 4.5, servo4 = s / 3)."""

    out_scale: float = 0.1
    sign_x: float = -1.0
    sign_y: float = -1.0
    servo3_div: float = 4.5
    servo4_div: float = 3.0
    limits: tuple[tuple[float, float], ...] = ((0.0, 180.0),) * 4

    def increments(self, out_x: float, out_y: float) -> tuple[float, float, float, float]:
        """Servo 1..4 changes (deg) for PID outputs ``out_x``, ``out_y``."""
        dx = self.sign_x * out_x * self.out_scale
        s = self.sign_y * out_y * self.out_scale
        return dx, s, s / self.servo3_div, s / self.servo4_div

    def joints(self, anchor: Sequence[float], out_x: float, out_y: float) -> tuple[float, ...]:
        """Six servo angles: the anchor's servos 1-4 plus the increments (clamped to
        ``limits``), servos 5 and 6 as in the anchor."""
        a = [float(v) for v in anchor]
        inc = self.increments(out_x, out_y)
        for i in range(4):
            lo, hi = self.limits[i]
            a[i] = min(hi, max(lo, a[i] + inc[i]))
        return tuple(a)


def pixel_error(center: Sequence[float], target: Sequence[float]) -> tuple[float, float]:
    """(u - u0, v - v0) px: positive = the tag is right of / below the target point."""
    return float(center[0]) - float(target[0]), float(center[1]) - float(target[1])


def wrist_from_corners(corners: Sequence[Sequence[float]], center: Sequence[float], *,
                       fold_deg: float = 45.0, gain: float = 2.0, wrap_above_deg: float = 135.0,
                       wrap_by_deg: float = 90.0) -> float:
    """Servo 5 (deg) from the tag's corners, the seed's rule (S: apriltag_follow): a = angle of
    corner[0] - centre (deg, image axes); c = |a| - ``fold_deg`` if |a| > 90 else |a|;
    servo 5 = ``gain`` * c, minus ``wrap_by_deg`` if over ``wrap_above_deg``."""
    vx = float(corners[0][0]) - float(center[0])
    vy = float(corners[0][1]) - float(center[1])
    a = math.degrees(math.atan2(vy, vx))
    c = abs(a) - fold_deg if abs(a) > 90 else abs(a)
    s5 = gain * c
    return s5 - wrap_by_deg if s5 > wrap_above_deg else s5


def image_jacobian(project: Callable[[Sequence[float]], Sequence[float]],
                   joints: Sequence[float], mapping: JointMapping, h_deg: float = 0.5, *,
                   central: bool = False) -> list[list[float]]:
    """2 x 2 image Jacobian d(u, v)/d(a, s) (px/deg) of a fixed arm-frame point, by forward
    (or ``central``) differences: ``project(joints)`` gives the point's pixel; ``a`` moves
    servo 1, ``s`` moves servos 2-4 coupled as ``mapping`` couples them (s, s / servo3_div,
    s / servo4_div). Forward differences cost 3 projections (FK) and are accurate to a few %
    at 0.5 deg, plenty for a servo gain."""
    def shifted(da: float, ds: float) -> Sequence[float]:
        return project(coupled_shift(joints, mapping, da, ds))

    cols = []
    base = None if central else project([float(v) for v in joints])
    for da, ds in ((h_deg, 0.0), (0.0, h_deg)):
        p = shifted(da, ds)
        m, h = (shifted(-da, -ds), 2 * h_deg) if central else (base, h_deg)
        cols.append(((p[0] - m[0]) / h, (p[1] - m[1]) / h))
    return [[cols[0][0], cols[1][0]], [cols[0][1], cols[1][1]]]


def coupled_shift(joints: Sequence[float], mapping: JointMapping, da: float,
                  ds: float) -> list[float]:
    """``joints`` (deg) with servo 1 moved by ``da`` and servos 2-4 by ``ds`` coupled as
    ``mapping`` couples them (ds, ds / servo3_div, ds / servo4_div): the moves the image
    Jacobian's columns are taken along."""
    q = [float(v) for v in joints]
    q[0] += da
    q[1] += ds
    q[2] += ds / mapping.servo3_div
    q[3] += ds / mapping.servo4_div
    return q


def centring_step(error: Sequence[float], jacobian: Sequence[Sequence[float]], *,
                  gain: float = 1.0, max_step_deg: float = 6.0) -> tuple[float, float] | None:
    """(a, s) degrees that move the pixel error ``error`` (u, v px) to zero to first order
    (``-gain * J^-1 error``), each clamped to +-``max_step_deg`` (a rate limit: at most that
    much per command); None when J is singular."""
    (a, b), (c, d) = jacobian
    det = a * d - b * c
    if not math.isfinite(det) or abs(det) < 1e-9:
        return None
    ex, ey = float(error[0]), float(error[1])
    da = -gain * (d * ex - b * ey) / det
    ds = -gain * (-c * ex + a * ey) / det
    lim = max_step_deg
    return max(-lim, min(lim, da)), max(-lim, min(lim, ds))
