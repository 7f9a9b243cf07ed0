"""Kalman tracks of AprilTag centres in the image (pixel-centre coordinates, u right, v down).

One constant-velocity track per tag id, built on :class:`filterpy.kalman.KalmanFilter`.
Pure: detections and timestamps (seconds, from the caller's monotonic clock) come in, track
objects come out; nothing here reads a clock, sleeps or does I/O.

Model (per frame, ``dt`` = this frame's timestamp minus the previous one, in s; non-uniform)::

    state        x = [u, v, du/dt, dv/dt]^T              px, px, px/s, px/s
    transition   F(dt) = [[1, 0, dt, 0],
                          [0, 1, 0, dt],
                          [0, 0, 1,  0],
                          [0, 0, 0,  1]]
    measurement  z = [u, v]^T = H x,  H = [[1, 0, 0, 0],
                                           [0, 1, 0, 0]]
    meas. noise  R = sigma_m^2 I_2                        px^2      (sigma_m = measurement_sigma_px)
    proc. noise  continuous white-noise acceleration (CWNA), spectral density q in px^2/s^3,
                 the same on both axes and uncorrelated between them; exact discretisation
                 (Bar-Shalom, Li & Kirubarajan 2001, eq. 6.2.2-12; Labbe, ch. 7):
                     Q(dt) = q * [[dt^3/3, 0,      dt^2/2, 0     ],
                                  [0,      dt^3/3, 0,      dt^2/2],
                                  [dt^2/2, 0,      dt,     0     ],
                                  [0,      dt^2/2, 0,      dt    ]]
    initial      x0 = [u0, v0, 0, 0],  P0 = diag(sigma_m^2, sigma_m^2, sigma_v0^2, sigma_v0^2)
                 (sigma_v0 = initial_velocity_sigma_px_s: a tag may already move when first seen)

Cost. The filter itself (predict, update) is filterpy's; what the tracker asks of a track
besides (the gate's d^2 = y^T S^-1 y, the predicted search window, the speed's std) is read from
its x and P with the 2 x 2 algebra written out in scalars, the same numbers as the matrix form
(tests/test_tracks.py checks them), at a few microseconds a tag.

The continuous form is used rather than the discrete (piecewise-constant) one because it stays
consistent under a varying frame interval: two steps of dt/2 give the same Q as one step of dt.

Gating: before a measurement is used, its innovation y = z - H x_pred and S = H P_pred H^T + R give
the squared Mahalanobis distance d^2 = y^T S^-1 y, chi-square with 2 degrees of freedom if the
model holds. d^2 > ``gate`` (default 13.8 = 99.9 %) rejects the measurement: the track is only
predicted and the frame counts as a miss. After ``reinit_after_rejections`` consecutive rejections
the tag is taken to have really moved: the old track ends (``end_reason == "relocated"``) and a new
track (new serial) starts at the latest measurement.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

H = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])


# filterpy is imported by the tracker, not with this module: every path into ``filterpy.kalman``
# (``filterpy.kalman.kalman_filter`` too) first runs filterpy/__init__.py, which imports all of
# filterpy, ``filterpy.stats`` and with it scipy.stats (nearly all of the import's cost, which
# benchmarks/bench_startup.py prints), and kalman_filter.py imports filterpy.stats itself. So
# the commands that load this module's configuration and track nothing (``armsm graph``, the
# arm process of a cell) never pay it; a process that tracks pays it once, when it makes its
# tracker, before its first frame.


def transition_matrix(dt: float) -> np.ndarray:
    """F(dt) of the constant-velocity model; ``dt`` in s."""
    f = np.eye(4)
    f[0, 2] = f[1, 3] = dt
    return f


def process_noise(dt: float, q: float) -> np.ndarray:
    """Q(dt) of the continuous white-noise acceleration model; ``q`` in px^2/s^3, ``dt`` in s."""
    a, b, c = q * dt**3 / 3.0, q * dt**2 / 2.0, q * dt
    return np.array([[a, 0.0, b, 0.0], [0.0, a, 0.0, b], [b, 0.0, c, 0.0], [0.0, b, 0.0, c]])


@dataclass(frozen=True)
class TrackerConfig:
    """Tuning of :class:`TagTracker`. Units in the names; frames are tracker updates.

    - ``measurement_sigma_px``: std of a detected tag centre (R = sigma^2 I), px.
    - ``q_px2_s3``: spectral density q of the white acceleration noise (CWNA), px^2/s^3. Rule of
      thumb: sqrt(q * T) is the velocity change the model expects in one frame of T seconds.
      The default 1.0 (at 30 fps, 1.5 px) smooths the centre about 3.4x but is slow to notice a
      still tag starting to creep: about 0.8 s at 15 px/s; larger q answers faster, smooths less.
    - ``initial_velocity_sigma_px_s``: prior std of the velocity of a new track, px/s.
    - ``gate``: chi-square threshold (2 dof) on d^2 of the innovation; 13.8 = 99.9 %.
    - ``reinit_after_rejections``: consecutive gated-out measurements after which the track is
      re-initialised at the new place (new serial); 0 disables (then the track just ends after
      ``max_missed`` frames and the next detection starts a new one).
    - ``max_missed``: frames a track survives without an accepted measurement; one more ends it.
    - ``min_hits``: accepted measurements before a track is confirmed.
    - ``stationary_speed_px_s``, ``stationary_confidence``: defaults of
      :meth:`TagTrack.is_stationary`.
    """

    measurement_sigma_px: float = 1.5
    q_px2_s3: float = 1.0
    initial_velocity_sigma_px_s: float = 300.0
    gate: float = 13.8
    reinit_after_rejections: int = 3
    max_missed: int = 10
    min_hits: int = 3
    stationary_speed_px_s: float = 10.0
    stationary_confidence: float = 0.95

    def __post_init__(self) -> None:
        for name in ("measurement_sigma_px", "initial_velocity_sigma_px_s", "gate",
                     "stationary_speed_px_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"TrackerConfig.{name} must be finite and > 0, got {value!r}")
        if not (math.isfinite(self.q_px2_s3) and self.q_px2_s3 >= 0):
            raise ValueError(f"TrackerConfig.q_px2_s3 must be finite and >= 0, "
                             f"got {self.q_px2_s3!r}")
        if not 0.0 < self.stationary_confidence < 1.0:
            raise ValueError("TrackerConfig.stationary_confidence must be in (0, 1), "
                             f"got {self.stationary_confidence!r}")
        for name in ("reinit_after_rejections", "max_missed"):
            if getattr(self, name) < 0:
                raise ValueError(f"TrackerConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        if self.min_hits < 1:
            raise ValueError(f"TrackerConfig.min_hits must be >= 1, got {self.min_hits!r}")


def _chi2_2dof_quantile(p: float) -> float:
    """Quantile of the chi-square distribution with 2 dof (closed form: -2 ln(1 - p))."""
    return -2.0 * math.log1p(-p)


class TagTrack:
    """One tag id followed over consecutive frames. Updated in place by :class:`TagTracker`.

    Attributes: ``tag_id``; ``serial`` (unique per tracker, new on re-acquisition/relocation);
    ``hits`` (accepted measurements); ``missed`` (consecutive frames without one); ``age``
    (frames since birth, birth frame = 1); ``first_time``, ``last_time`` (time the state refers to,
    the tracker's latest frame), ``last_seen`` (time of the last accepted measurement), all in s;
    ``rejections`` (consecutive gated-out measurements); ``alive``; ``end_reason`` (None, "missed"
    or "relocated").
    """

    def __init__(self, tag_id: Any, serial: int, center: np.ndarray, t: float,
                 config: TrackerConfig) -> None:
        self.tag_id = tag_id
        self.serial = serial
        self.config = config
        from filterpy.kalman import KalmanFilter  # loaded by the tracker (TagTracker)

        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.x = np.array([[float(center[0])], [float(center[1])], [0.0], [0.0]])
        sm2 = config.measurement_sigma_px**2
        sv2 = config.initial_velocity_sigma_px_s**2
        kf.P = np.diag([sm2, sm2, sv2, sv2])
        kf.H = H.copy()
        kf.R = np.eye(2) * sm2
        self._kf = kf
        self.hits = 1
        self.missed = 0
        self.rejections = 0
        self.age = 1
        self.first_time = t
        self.last_time = t
        self.last_seen = t
        self.alive = True
        self.end_reason: str | None = None

    @property
    def id(self) -> Any:
        """The tag id (same as ``tag_id``)."""
        return self.tag_id

    @property
    def state(self) -> np.ndarray:
        """Copy of x = [u, v, du/dt, dv/dt] at ``last_time`` (px, px/s), shape (4,)."""
        return self._kf.x[:, 0].copy()

    @property
    def covariance(self) -> np.ndarray:
        """Copy of P (4x4, units of x squared) at ``last_time``."""
        return self._kf.P.copy()

    @property
    def center(self) -> tuple[float, float]:
        """Filtered centre (u, v), px, at ``last_time``."""
        x = self._kf.x
        return float(x[0, 0]), float(x[1, 0])

    @property
    def velocity(self) -> tuple[float, float]:
        """Filtered velocity (du/dt, dv/dt), px/s."""
        x = self._kf.x
        return float(x[2, 0]), float(x[3, 0])

    @property
    def speed(self) -> float:
        """|velocity|, px/s."""
        return math.hypot(*self.velocity)

    @property
    def speed_sigma(self) -> float:
        """Std of the velocity along its least certain direction, px/s.

        sqrt of the largest eigenvalue of the 2x2 velocity covariance: an upper bound on the
        first-order std of ``speed`` in any direction, and still defined at zero speed.
        """
        p = self._kf.P
        a, d, b = float(p[2, 2]), float(p[3, 3]), 0.5 * float(p[2, 3] + p[3, 2])
        return largest_std(a, b, d)

    @property
    def confirmed(self) -> bool:
        """At least ``config.min_hits`` accepted measurements."""
        return self.hits >= self.config.min_hits

    def speed_upper_bound(self, confidence: float | None = None) -> float:
        """Speed that the true speed stays below with probability >= ``confidence``, px/s.

        speed + sqrt(chi2_2(confidence)) * speed_sigma: the disk of that radius around zero holds
        the whole ``confidence`` ellipse of the velocity estimate (Gaussian assumption).
        """
        c = self.config.stationary_confidence if confidence is None else confidence
        if not 0.0 < c < 1.0:
            raise ValueError(f"confidence must be in (0, 1), got {c!r}")
        return self.speed + math.sqrt(_chi2_2dof_quantile(c)) * self.speed_sigma

    def is_stationary(self, max_speed_px_s: float | None = None,
                      confidence: float | None = None) -> bool:
        """True if the tag is still: ``speed_upper_bound(confidence) < max_speed_px_s``.

        Also requires a live, confirmed track whose latest frame had an accepted measurement
        (a missed or gated-out frame answers False). Defaults come from the config. A tag that
        starts to move slowly is noticed only once the velocity estimate catches up (see q_px2_s3).
        """
        limit = self.config.stationary_speed_px_s if max_speed_px_s is None else max_speed_px_s
        if not limit > 0:
            raise ValueError(f"max_speed_px_s must be > 0, got {limit!r}")
        if not (self.alive and self.confirmed and self.missed == 0):
            return False
        return self.speed_upper_bound(confidence) < limit

    def predict(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(x, P) predicted to time ``t`` (s, >= ``last_time``) without changing the track."""
        dt = _check_time(t) - self.last_time
        if dt < 0:
            raise ValueError(f"cannot predict backwards: t={t} s < last_time={self.last_time} s")
        f = transition_matrix(dt)
        x = f @ self._kf.x
        p = f @ self._kf.P @ f.T + process_noise(dt, self.config.q_px2_s3)
        return x[:, 0], p

    def predicted_window(self, t: float) -> tuple[float, float, float, float]:
        """(u, v, sigma, speed) predicted to ``t`` (s, >= ``last_time``) without changing the
        track: the centre (px), sqrt of the largest eigenvalue of the 2 x 2 position covariance
        (px) and |velocity| (px/s). What :meth:`predict` gives, without building arrays."""
        dt = _check_time(t) - self.last_time
        if dt < 0:
            raise ValueError(f"cannot predict backwards: t={t} s < last_time={self.last_time} s")
        q = self.config.q_px2_s3
        (u, v, du, dv), p = self._kf.x[:, 0].tolist(), self._kf.P.tolist()
        # the position block of F P F^T + Q(dt) (F, Q: module doc), written out
        qa = q * dt**3 / 3.0
        a = p[0][0] + dt * (p[0][2] + p[2][0]) + dt * dt * p[2][2] + qa
        d = p[1][1] + dt * (p[1][3] + p[3][1]) + dt * dt * p[3][3] + qa
        b = 0.5 * (p[0][1] + p[1][0] + dt * (p[0][3] + p[2][1] + p[1][2] + p[3][0])) \
            + dt * dt * 0.5 * (p[2][3] + p[3][2])
        return u + dt * du, v + dt * dv, largest_std(a, b, d), math.hypot(du, dv)

    def __repr__(self) -> str:
        u, v = self.center
        du, dv = self.velocity
        return (f"TagTrack(id={self.tag_id!r}, serial={self.serial}, center=({u:.1f}, {v:.1f}), "
                f"velocity=({du:.1f}, {dv:.1f}), hits={self.hits}, missed={self.missed}, "
                f"alive={self.alive})")

    # --- used by TagTracker ---
    def _step(self, f: np.ndarray, q: np.ndarray, t: float) -> None:
        """Predict to ``t`` with F(dt) and Q(dt) (the tracker builds them once a frame)."""
        self._kf.predict(F=f, Q=q)
        self.last_time = t
        self.age += 1

    def innovation_distance_sq(self, z: Any) -> float:
        """d^2 = y^T S^-1 y of a measured centre ``z`` = (u, v) px against the track as it is
        now (y = z - H x, S = H P H^T + R; the 2 x 2 S inverted in closed form): the gate
        compares it with ``TrackerConfig.gate``."""
        x, p, r = self._kf.x, self._kf.P, self._kf.R
        y0, y1 = float(z[0]) - float(x[0, 0]), float(z[1]) - float(x[1, 0])
        s00, s11 = float(p[0, 0] + r[0, 0]), float(p[1, 1] + r[1, 1])
        s01 = 0.5 * float(p[0, 1] + p[1, 0] + r[0, 1] + r[1, 0])
        det = s00 * s11 - s01 * s01
        return (y0 * y0 * s11 - 2.0 * y0 * y1 * s01 + y1 * y1 * s00) / det

    def _accept(self, z: Any, t: float) -> None:
        self._kf.update(np.array([[float(z[0])], [float(z[1])]]))
        self.hits += 1
        self.missed = 0
        self.rejections = 0
        self.last_seen = t

    def _end(self, reason: str) -> None:
        self.alive = False
        self.end_reason = reason


def largest_std(a: float, b: float, d: float) -> float:
    """sqrt of the largest eigenvalue of the symmetric 2 x 2 covariance [[a, b], [b, d]] (units
    of its square roots): the largest std in any direction."""
    return math.sqrt(max(0.5 * (a + d) + math.hypot(0.5 * (a - d), b), 0.0))


def _check_time(t: float) -> float:
    t = float(t)
    if not math.isfinite(t):
        raise ValueError(f"timestamp must be finite, got {t!r}")
    return t


def _parse(det: Any) -> tuple[Any, Any]:
    """(tag id, centre (u, v) px as a float pair or array) from an object with ``.id``/``.tag_id``
    and ``.center``, or an ``(id, (u, v))`` pair."""
    if hasattr(det, "center") and (hasattr(det, "id") or hasattr(det, "tag_id")):
        tag_id = det.id if hasattr(det, "id") else det.tag_id
        center = det.center
    elif isinstance(det, (tuple, list)) and len(det) == 2:
        tag_id, center = det
    else:
        raise ValueError(f"detection needs .id and .center or be (id, (u, v)), got {det!r}")
    if type(center) is tuple and len(center) == 2:  # fast path: TagDetection.center
        u, v = center
        if type(u) is float and type(v) is float and math.isfinite(u) and math.isfinite(v):
            return tag_id, center
    try:
        c = np.asarray(center, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        c = np.empty(0)
    if c.shape != (2,) or not np.all(np.isfinite(c)):
        raise ValueError(f"detection centre of tag {tag_id!r} must be 2 finite numbers (u, v) px, "
                         f"got {center!r}")
    return tag_id, c


class TagTracker:
    """Tracks of tag centres, one live track per tag id.

    ``update(detections, timestamp)`` takes detections as objects with ``.id`` (or ``.tag_id``, as
    dt-apriltags has) and ``.center`` (u, v) in px, or as ``(id, (u, v))`` pairs. If one id shows up
    more than once in a frame, the measurement nearest (Mahalanobis) to the track's prediction is
    used and the others are ignored; for a new id the first one wins.
    """

    def __init__(self, config: TrackerConfig | None = None) -> None:
        import filterpy.kalman  # noqa: F401 - here, before the first frame (module comment)

        self.config = config or TrackerConfig()
        self._tracks: dict[Any, TagTrack] = {}
        self._serial = 0
        self._time: float | None = None
        self.lost: list[TagTrack] = []

    @property
    def time(self) -> float | None:
        """Timestamp of the latest update, s (None before the first)."""
        return self._time

    @property
    def tracks(self) -> list[TagTrack]:
        """All live tracks, tentative ones included, sorted by serial."""
        return sorted(self._tracks.values(), key=lambda tr: tr.serial)

    @property
    def confirmed(self) -> list[TagTrack]:
        """Live tracks with at least ``min_hits`` accepted measurements, sorted by serial."""
        return [tr for tr in self.tracks if tr.confirmed]

    def get(self, tag_id: Any) -> TagTrack | None:
        """The live track of ``tag_id`` (tentative or confirmed), or None."""
        return self._tracks.get(tag_id)

    def update(self, detections: Iterable[Any], timestamp: float) -> list[TagTrack]:
        """Advance all tracks to ``timestamp`` (s) and fold in this frame's detections.

        Returns the live confirmed tracks. ``self.lost`` then lists the tracks that ended in this
        update (``end_reason`` "missed": more than ``max_missed`` frames without an accepted
        measurement; "relocated": replaced after ``reinit_after_rejections`` rejections).
        Raises ValueError if ``timestamp`` is not finite or not later than the previous one;
        the tracker is left unchanged then, as it is for a malformed detection.
        """
        t = _check_time(timestamp)
        if self._time is not None and t - self._time <= 0:
            raise ValueError(f"timestamps must increase: got {t} s after {self._time} s "
                             f"(dt = {t - self._time} s)")
        by_id: dict[Any, list[np.ndarray]] = {}
        for det in detections:
            tag_id, c = _parse(det)
            by_id.setdefault(tag_id, []).append(c)

        cfg = self.config
        lost: list[TagTrack] = []
        if self._tracks:  # every track was last stepped at self._time: one F and Q for all
            dt = t - self._time
            f, q = transition_matrix(dt), process_noise(dt, cfg.q_px2_s3)
        for tag_id, track in list(self._tracks.items()):
            track._step(f, q, t)
            zs = by_id.pop(tag_id, None)
            if zs is None:
                track.missed += 1
            else:
                d2, z = min(((track.innovation_distance_sq(z), z) for z in zs), key=lambda p: p[0])
                if d2 <= cfg.gate:
                    track._accept(z, t)
                else:
                    track.missed += 1
                    track.rejections += 1
                    n_reinit = cfg.reinit_after_rejections
                    if n_reinit and track.rejections >= n_reinit:
                        track._end("relocated")
                        lost.append(track)
                        self._tracks[tag_id] = self._new_track(tag_id, z, t)
                        continue
            if track.missed > cfg.max_missed:
                track._end("missed")
                lost.append(track)
                del self._tracks[tag_id]
        for tag_id, zs in by_id.items():
            self._tracks[tag_id] = self._new_track(tag_id, zs[0], t)
        self._time = t
        self.lost = lost
        return self.confirmed

    def _new_track(self, tag_id: Any, z: np.ndarray, t: float) -> TagTrack:
        self._serial += 1
        return TagTrack(tag_id, self._serial, z, t, self.config)
