"""The tag's arm-frame motion over the grasp decision's stillness window (``armsm.track``):
a least-squares line of the located points against time, split into the speed across the
camera's view (from the pixels: precise) and along it (from the depth: coarse), each with an
upper confidence bound, and a change test on the newest frames. Plain floats and running sums:
the window is ~10 points, where numpy's per-call overhead would dominate.

The grasp decision is not a frame count and does not wait for the servo. The located points of
the last ``settle_s`` (one track; ``StillnessTracker``) are fitted with a line against time:
the tag's arm-frame velocity, split into across the view and along it, each with an upper
confidence bound (speed + ``still_sigmas`` std, the std from the fit residuals, floored by
``lateral_sigma_floor_mm``/``depth_sigma_floor_mm``), and a change test on the newest frames
(a creep that began a few frames ago). ``still``: both bounds under
``still_mm_s``/``still_axial_mm_s`` and the change test passed. A tag the arm follows
perfectly is still in the image; only this arm-frame estimate sees it move, and the camera's
own motion is in it through FK, so the arm need not have settled. The fit keeps running sums
of the window (plain floats), updated as frames come and go.

``config`` below is a ``armsm.trackconfig.TrackConfig``; the fields read are ``settle_s``,
``min_depth_frames``, ``still_mm_s``, ``still_axial_mm_s``, ``still_sigmas``,
``lateral_sigma_floor_mm``, ``depth_sigma_floor_mm``, ``depth_step_mm`` and ``lead_frames``.
Units: mm, s, mm/s; points in the arm frame, the axis a unit vector there.

Depth comes in steps (``depth_step_mm``: 1 mm readings). While the arm settles the camera
drifts a fraction of a mm along the view, so a still tag's depth is read as one value and then
the next: errors of up to half a step, in runs, which tilt a 0.3 s line fit by up to
step / 2 * sum|t - mean t| / sum (t - mean t)^2 (4.5 mm/s over 10 frames at 30 fps) and shift
the change test's means by up to a step. The data cannot tell such a step from a slow motion
along the view (a 0.3 s window of 1 mm readings certifies no better than ~2 step / 0.3 s =
6.7 mm/s there), so the axial bound counts only what the steps cannot explain: (fitted axial
speed - that tilt, at least 0) + ``still_sigmas`` std, and the change test along the view
allows one step. Motion purely along the line of sight is then refused only from ~7-10 mm/s
(every time from 10 mm/s; before, with the steps counted as motion, from ~4-5 mm/s, and a still
tag was held back while a step crossed the window); every other motion is certified across
the view (a tag on the table moving at v moves at >= 0.9 v across a view looking 65 deg down).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, NamedTuple

if TYPE_CHECKING:
    from armsm.trackconfig import TrackConfig


class ArmMotion(NamedTuple):
    """The tag's motion in the arm frame over the stillness window: least-squares line fit of
    the located points (mm) against time (s). ``point``: fitted position at the latest frame;
    ``velocity`` (mm/s, 3); ``lateral``/``axial``: speed across / along the camera's optical
    axis (mm/s); ``lateral_sigma``/``axial_sigma``: std of those (mm/s) from the fit residuals
    (floored by the configured measurement noise); ``lateral_ucb``/``axial_ucb``: speed +
    ``still_sigmas`` * std, the bounds the decision uses (along the view: the speed beyond
    ``axial_step``, the most that depth steps can tilt the fit, mm/s; see the module doc);
    ``n`` frames over ``span_s``; ``recent_ok``: the newest frames agree with the line through
    the earlier ones (``_recent_ok``). A named tuple: made every frame, it is cheap."""

    point: tuple[float, float, float]
    velocity: tuple[float, float, float]
    lateral: float
    axial: float
    lateral_sigma: float
    axial_sigma: float
    lateral_ucb: float
    axial_ucb: float
    n: int
    span_s: float
    recent_ok: bool = True
    axial_step: float = 0.0

    def still(self, config: TrackConfig) -> bool:
        return (self.lateral_ucb < config.still_mm_s and self.axial_ucb < config.still_axial_mm_s
                and self.recent_ok)

    def describe(self) -> str:
        return (f"{self.lateral:.2f} mm/s across (bound {self.lateral_ucb:.2f}), "
                f"{self.axial:.2f} mm/s along the view (bound {self.axial_ucb:.2f}) over "
                f"{self.n} frames")


def window_sums(w: Sequence, lo: int, hi: int, t0: float, x0: float, y0: float,
                z0: float) -> tuple:
    """Sums over the window entries ``w[lo:hi]`` ((time, (x, y, z)) pairs), times and points
    shifted by ``t0`` and ``(x0, y0, z0)`` (a point of the window, so that the centred moments
    below lose nothing to cancellation): (n, St, Stt, Sx, Sy, Sz, Stx, Sty, Stz, Sxx, Syy, Szz,
    Sxy, Sxz, Syz). Plain floats: the window is ~10 points, where numpy's per-call overhead
    dominates."""
    st = stt = sx = sy = sz = stx = sty = stz = sxx = syy = szz = sxy = sxz = syz = 0.0
    for i in range(lo, hi):
        ti, (xi, yi, zi) = w[i]
        c = ti - t0
        x, y, z = xi - x0, yi - y0, zi - z0
        st += c
        stt += c * c
        sx += x
        sy += y
        sz += z
        stx += c * x
        sty += c * y
        stz += c * z
        sxx += x * x
        syy += y * y
        szz += z * z
        sxy += x * y
        sxz += x * z
        syz += y * z
    return (hi - lo, st, stt, sx, sy, sz, stx, sty, stz, sxx, syy, szz, sxy, sxz, syz)


def line_fit(s: tuple) -> tuple:
    """Least-squares line against time from ``window_sums``: (mean time, sum of squared centred
    times, mean point, velocity, residual scatter (Sxx, Syy, Szz, Sxy, Sxz, Syz): the sums of
    products of the residuals, i.e. the centred scatter minus what the line explains), all in
    the shifted coordinates of the sums."""
    n, st, stt, sx, sy, sz, stx, sty, stz, sxx, syy, szz, sxy, sxz, syz = s
    tm, mx, my, mz = st / n, sx / n, sy / n, sz / n
    den = stt - st * tm
    bx, by, bz = stx - st * mx, sty - st * my, stz - st * mz  # sum of centred t * centred p
    cxx, cyy, czz = sxx - sx * mx, syy - sy * my, szz - sz * mz
    cxy, cxz, cyz = sxy - sx * my, sxz - sx * mz, syz - sy * mz
    if den > 0:  # (times are strictly increasing here; a single instant has no velocity)
        vx, vy, vz = bx / den, by / den, bz / den
        cxx, cyy, czz = cxx - bx * vx, cyy - by * vy, czz - bz * vz
        cxy, cxz, cyz = cxy - bx * vy, cxz - bx * vz, cyz - by * vz
    else:
        den = vx = vy = vz = 0.0
    return tm, den, (mx, my, mz), (vx, vy, vz), (cxx, cyy, czz, cxy, cxz, cyz)


def _noise(config: TrackConfig, scatter, a, dof: int) -> tuple[float, float]:
    """(lateral, axial) per-frame std (mm) from a line fit's residual scatter (``line_fit``),
    floored; ``a`` the unit axis: the axial sum of squares is a' S a, the lateral the rest of
    the trace."""
    sxx, syy, szz, sxy, sxz, syz = scatter
    ax, ay, az = a
    ss_ax = (ax * ax * sxx + ay * ay * syy + az * az * szz
             + 2.0 * (ax * ay * sxy + ax * az * sxz + ay * az * syz))
    ss_lat = sxx + syy + szz - ss_ax
    s_lat = math.sqrt(ss_lat / (2 * dof)) if ss_lat > 0 else 0.0
    s_ax = math.sqrt(ss_ax / dof) if ss_ax > 0 else 0.0
    f_lat, f_ax = config.lateral_sigma_floor_mm, config.depth_sigma_floor_mm
    return (s_lat if s_lat > f_lat else f_lat), (s_ax if s_ax > f_ax else f_ax)


def _split(vec, a) -> tuple[float, float]:
    """(signed component along ``a``, norm of the rest) of a 3-vector."""
    d = vec[0] * a[0] + vec[1] * a[1] + vec[2] * a[2]
    return d, math.sqrt((vec[0] - d * a[0]) ** 2 + (vec[1] - d * a[1]) ** 2
                        + (vec[2] - d * a[2]) ** 2)


def _minus(a: tuple, b: tuple) -> tuple:
    return tuple([x - y for x, y in zip(a, b)])


class Window(list):
    """The stillness window: (time, (x, y, z)) entries (plain floats), oldest first, with the
    running ``window_sums`` of all of them (``sums``) about the reference ``ref`` (time, x, y, z of
    an entry), updated as entries come (``add``) and go (``drop_before``) instead of summed
    again every frame. Rebuilt from scratch about its oldest entry once every entry there was
    at the last rebuild has left, so the shift stays within about two windows of motion and
    rounding cannot accumulate."""

    def __init__(self) -> None:
        super().__init__()
        self.ref: tuple[float, float, float, float] | None = None
        self.sums: list[float] | None = None
        self._left = 0

    def add(self, t: float, p: tuple[float, float, float]) -> None:
        self.append((t, p))
        if self.ref is None:
            self._rebuild()
        else:
            self._accumulate(t, p, 1.0)

    def drop_before(self, horizon: float) -> None:
        k = 0
        while k < len(self) and self[k][0] < horizon:
            k += 1
        if not k:
            return
        self._left -= k
        if self._left <= 0 or k == len(self):
            del self[:k]
            self._rebuild()
            return
        for i in range(k):
            self._accumulate(self[i][0], self[i][1], -1.0)
        del self[:k]

    def _accumulate(self, t: float, p: tuple[float, float, float], sign: float) -> None:
        """Add (``sign`` 1) or remove (-1) one entry's terms from the running sums."""
        t0, x0, y0, z0 = self.ref
        c, x, y, z = t - t0, p[0] - x0, p[1] - y0, p[2] - z0
        cs, xs, ys, zs = c * sign, x * sign, y * sign, z * sign
        s = self.sums
        s[0] += sign
        s[1] += cs
        s[2] += c * cs
        s[3] += xs
        s[4] += ys
        s[5] += zs
        s[6] += c * xs
        s[7] += c * ys
        s[8] += c * zs
        s[9] += x * xs
        s[10] += y * ys
        s[11] += z * zs
        s[12] += x * ys
        s[13] += x * zs
        s[14] += y * zs

    def _rebuild(self) -> None:
        if not self:
            self.ref, self.sums, self._left = None, None, 0
            return
        t0, (x0, y0, z0) = self[0]
        self.ref = (t0, x0, y0, z0)
        self.sums = list(window_sums(self, 0, len(self), t0, x0, y0, z0))
        self._left = len(self)

    def tail(self, k: int) -> tuple:
        """``window_sums`` of the newest ``k`` entries about ``ref`` (``sums[0]``, the count, is a
        float in the running sums)."""
        return window_sums(self, len(self) - k, len(self), *self.ref)


def fit_motion(config: TrackConfig, times, points, axis) -> ArmMotion | None:
    """``ArmMotion`` from arm-frame points (N x 3 mm) at ``times`` (s) with the camera's optical
    axis ``axis`` (unit, arm frame) at the latest one; None: fewer than ``min_depth_frames``
    points or a span under 80 % of ``settle_s``."""
    w = Window()
    for t, q in zip(times, points):
        w.append((float(t), (float(q[0]), float(q[1]), float(q[2]))))
    w._rebuild()
    return fit_window(config, w, (float(axis[0]), float(axis[1]), float(axis[2])))


def fit_window(config: TrackConfig, w: Window, a, late: tuple | None = None
                ) -> ArmMotion | None:
    """``fit_motion`` on the window ``w`` and the unit axis ``a``, from the window's running
    sums; ``late``: ``w.tail(RECENT)`` when already computed (the change test's newest
    points; the earlier ones' sums are the rest)."""
    n = len(w)
    if n < max(3, config.min_depth_frames):
        return None
    t0, x0, y0, z0 = w.ref
    t1 = w[-1][0]
    span = t1 - w[0][0]
    if span < 0.8 * config.settle_s:
        return None
    tm, den, pm, vel, scatter = line_fit(w.sums)
    s_lat, s_ax = _noise(config, scatter, a, n - 2)
    v_ax, v_lat = _split(vel, a)
    sd = math.sqrt(den)
    k = config.still_sigmas / sd
    dt = t1 - t0 - tm
    point = (pm[0] + vel[0] * dt + x0, pm[1] + vel[1] * dt + y0, pm[2] + vel[2] * dt + z0)
    # depth steps: readings off by up to half a step, in runs (a slowly drifting true depth is
    # read as one value, then the next), bias the slope by at most step / 2 * sum|t - mean t| /
    # sum (t - mean t)^2; the axial bound counts only the fitted speed beyond that
    q = 0.0
    if config.depth_step_mm > 0:
        tc, sa = t0 + tm, 0.0
        for e in w:
            sa += abs(e[0] - tc)
        q = 0.5 * config.depth_step_mm * sa / den
    recent = True
    if n >= RECENT + 4:
        late = late if late is not None else w.tail(RECENT)
        recent = _recent_ok(config, _minus(w.sums, late), late, a)
    return ArmMotion(point, vel, v_lat, abs(v_ax), s_lat / sd, s_ax / sd, v_lat + k * s_lat,
                     max(0.0, abs(v_ax) - q) + k * s_ax, n, span, recent, q)


#: the change test's newest frames
RECENT = 3


def _recent_ok(config: TrackConfig, early: tuple, late: tuple, a) -> bool:
    """Change test: the mean of the newest ``RECENT`` points must sit where the earlier ones
    sat (their mean; the residual noise of a line through them, floored, gives the std), within
    ``still_sigmas`` std, across and along the view apart. The line fit over the whole window
    dilutes a creep that began a few frames ago; this does not. ``early``/``late``: ``window_sums``
    of the earlier and the newest points (same shift); ``a``: the unit axis."""
    ne, m = early[0], late[0]
    _, _, pm, _, scatter = line_fit(early)
    s_lat, s_ax = _noise(config, scatter, a, ne - 2)
    d = (late[3] / m - pm[0], late[4] / m - pm[1], late[5] / m - pm[2])  # "still" predicts
    scale = math.sqrt(1.0 / m + 1.0 / ne)                                # them where the
    d_ax, d_lat = _split(d, a)                                           # earlier ones sat
    k = config.still_sigmas
    # along the view, two means of readings each off by up to half a depth step can differ by
    # a whole step without any motion
    return d_lat < k * s_lat * scale and \
        max(0.0, abs(d_ax) - max(0.0, config.depth_step_mm)) < k * s_ax * scale


class StillnessTracker:
    """The followed tag's located arm-frame points over the last ``settle_s`` (one track: a
    new track serial starts afresh), the motion fitted to them at every located frame
    (``motion``), and the feed-forward velocity of the visual servo (``lead``: a line through
    the newest ``lead_frames`` points, short so that it lets go within ~0.1 s of a stop and
    the arm does not overshoot; the noise it lets through is ~0.2 mm/s here)."""

    def __init__(self, config: TrackConfig) -> None:
        self.config = config
        self.reset()

    def reset(self) -> None:
        """Forget the window (a new search)."""
        self.window = Window()
        self.serial: object = None
        #: the tag's arm-frame motion at the latest located frame, or None (too few points in
        #: the window, or no point in that frame)
        self.motion: ArmMotion | None = None
        #: the arm-frame velocity (mm/s) through the newest ``lead_frames`` points at the latest
        #: located frame, or None
        self.lead: tuple[float, float, float] | None = None

    def update(self, serial: object, t: float, point: tuple[float, float, float] | None,
               axis: tuple[float, float, float] | None) -> ArmMotion | None:
        """One frame of the track ``serial`` exposed at ``t`` (s): its located arm-frame
        ``point`` (mm; None: no valid depth in this frame) and the camera's optical ``axis``
        (unit, arm frame; needed with a point). Points older than ``settle_s`` leave the
        window. Returns (and keeps) the fitted motion, None without a point or with too few."""
        cfg = self.config
        w = self.window
        if serial != self.serial:
            self.serial = serial
            self.window = w = Window()
        if point is not None:
            w.add(t, point)
        w.drop_before(t - cfg.settle_s - 1e-6)
        self.motion, self.lead = None, None
        if point is None:
            return None
        n, k = len(w), cfg.lead_frames
        if n >= max(3, k):
            _, den, _, vel, _ = line_fit(w.tail(k))
            self.lead = vel if den > 0 else None
        late = w.tail(RECENT) if n >= RECENT + 4 else None
        self.motion = fit_window(cfg, w, axis, late)
        return self.motion
