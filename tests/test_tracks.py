"""Tests of vision.tracks on synthetic tag centres (fixed seeds, 30 fps unless stated)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise

from vision.tracks import (
    H,
    TagTracker,
    TrackerConfig,
    process_noise,
    transition_matrix,
)

FPS = 30.0
SIGMA = 1.5  # px, detector centre noise used throughout (= default measurement_sigma_px)


@dataclass
class Det:
    id: int
    center: tuple[float, float]


def simulate(velocity, seed, n, start=(320.0, 240.0), times=None, config=None):
    """Run one tag through a tracker; returns (times, true, raw, filtered centres, velocities,
    stationary flags, tracker)."""
    rng = np.random.default_rng(seed)
    times = np.arange(n) / FPS if times is None else np.asarray(times)
    true = np.asarray(start) + np.outer(times, velocity)
    raw = true + rng.normal(0.0, SIGMA, true.shape)
    tracker = TagTracker(config)
    fil, vel, still = [], [], []
    for t, z in zip(times, raw, strict=True):
        tracker.update([Det(7, tuple(z))], t)
        track = tracker.get(7)
        fil.append(track.center)
        vel.append(track.velocity)
        still.append(track.is_stationary())
    return times, true, raw, np.array(fil), np.array(vel), np.array(still), tracker


# --- the model matrices ---------------------------------------------------------------------


def test_model_matrices_match_textbook_and_filterpy():
    dt, q = 0.04, 3.0
    f = transition_matrix(dt)
    assert np.array_equal(f @ np.array([1.0, 2.0, 10.0, -5.0]), [1.4, 1.8, 10.0, -5.0])
    assert np.array_equal(H @ np.array([1.0, 2.0, 3.0, 4.0]), [1.0, 2.0])
    expected = Q_continuous_white_noise(dim=2, dt=dt, spectral_density=q, block_size=2,
                                        order_by_dim=False)
    assert np.allclose(process_noise(dt, q), expected)
    # continuous model: two half steps give the same Q as one full step
    fh, qh = transition_matrix(dt / 2), process_noise(dt / 2, q)
    assert np.allclose(fh @ qh @ fh.T + qh, process_noise(dt, q))


# --- smoothing, lag, velocity ---------------------------------------------------------------


@pytest.mark.slow
def test_static_tag_jitter_reduced_at_least_3x():
    """Std of the centre about the true position, pooled over 10 runs of 10 s (after 1 s).

    Pooled because the filtered centre wanders slowly: the std of one short run is itself noisy
    (one-run ratios range about 2.5 to 5; pooled ones 3.4 to 4.0; steady-state theory 3.4).
    """
    warm = int(1.0 * FPS)
    raw_dev, fil_dev = [], []
    for seed in range(10):
        _, true, raw, fil, _, _, _ = simulate((0.0, 0.0), seed, n=300)
        raw_dev.append(raw[warm:] - true[warm:])
        fil_dev.append(fil[warm:] - true[warm:])
    ratio = np.concatenate(raw_dev).std(axis=0) / np.concatenate(fil_dev).std(axis=0)
    assert np.all(ratio >= 3.0), ratio


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_constant_velocity_lag_and_velocity(seed):
    velocity = np.array([100.0, 0.0])  # px/s
    _, true, _, fil, vel, _, _ = simulate(velocity, seed, n=150)
    warm = int(1.0 * FPS)
    err = np.linalg.norm(fil[warm:] - true[warm:], axis=1)
    assert err.mean() < 1.0  # px: no systematic lag, only filtered noise
    assert err.max() < 2.5  # px
    assert abs((fil[warm:] - true[warm:])[:, 0].mean()) < 0.3  # px along the motion: no bias
    assert np.abs(vel[warm:] - velocity).max() < 4.0  # px/s


def test_variable_dt_and_dropped_frames():
    rng = np.random.default_rng(5)
    dts = rng.uniform(1 / 60, 1 / 15, 200)
    dts[[50, 51, 120]] = 0.25  # dropped frames
    times = np.cumsum(dts)
    velocity = np.array([-40.0, 60.0])
    _, true, _, fil, vel, _, tracker = simulate(velocity, 5, n=0, times=times)
    warm = times > times[0] + 1.5
    assert np.linalg.norm(fil[warm] - true[warm], axis=1).max() < 2.5
    assert np.abs(vel[warm] - velocity).max() < 5.0
    assert tracker.get(7).serial == 1  # never lost


# --- stationarity ---------------------------------------------------------------------------


def test_static_tag_becomes_stationary_quickly_and_stays():
    worst = 0.0
    for seed in range(20):
        times, _, _, _, _, still, _ = simulate((0.0, 0.0), seed, n=60)
        first = times[np.argmax(still)]
        assert still.any()
        worst = max(worst, first)
        assert still[times >= 1.0].mean() > 0.95
    assert worst < 0.8  # s after the first detection (median about 0.47 s at 1.5 px noise)


@pytest.mark.slow
def test_slow_tag_never_stationary():
    """15 px/s with 1.5 px noise, 100 seeds x 4 s: not one frame may say "stationary"."""
    config = TrackerConfig()
    n_tags, n_frames = 100, 120
    rng = np.random.default_rng(1234)
    angles = rng.uniform(0.0, 2 * np.pi, n_tags)
    vel = 15.0 * np.column_stack([np.cos(angles), np.sin(angles)])
    start = rng.uniform(100.0, 500.0, (n_tags, 2))
    tracker = TagTracker(config)
    false_still = 0
    for k in range(n_frames):
        t = k / FPS
        z = start + vel * t + rng.normal(0.0, SIGMA, (n_tags, 2))
        tracks = tracker.update(list(zip(range(n_tags), map(tuple, z), strict=True)), t)
        false_still += sum(tr.is_stationary() for tr in tracks)
    assert false_still == 0
    # and the velocity is actually measured (not just "unsure")
    speeds = np.array([tracker.get(i).speed for i in range(n_tags)])
    assert np.abs(speeds - 15.0).max() < 4.0


def test_is_stationary_threshold_and_confidence():
    *_, tracker = simulate((0.0, 0.0), 3, n=90)
    track = tracker.get(7)
    assert track.is_stationary()
    assert not track.is_stationary(max_speed_px_s=0.5)
    assert track.speed_upper_bound(0.99) > track.speed_upper_bound(0.5) > track.speed
    assert track.speed_sigma > 0
    with pytest.raises(ValueError, match="confidence"):
        track.is_stationary(confidence=1.0)
    with pytest.raises(ValueError, match="max_speed"):
        track.is_stationary(max_speed_px_s=0.0)


def test_unconfirmed_track_is_not_stationary():
    tracker = TagTracker(TrackerConfig(min_hits=3, initial_velocity_sigma_px_s=1e-3))
    tracker.update([(1, (10.0, 10.0))], 0.0)
    assert tracker.update([(1, (10.0, 10.0))], 0.1) == []  # tentative: not returned
    assert not tracker.get(1).is_stationary()
    assert [tr.tag_id for tr in tracker.update([(1, (10.0, 10.0))], 0.2)] == [1]
    assert tracker.get(1).is_stationary()


# --- gating, loss, relocation ---------------------------------------------------------------


def test_outlier_is_gated_and_does_not_drag_the_track():
    rng = np.random.default_rng(11)
    tracker = TagTracker()
    for k in range(60):
        tracker.update([(3, (200.0, 100.0) + rng.normal(0.0, SIGMA, 2))], k / FPS)
    track = tracker.get(3)
    before = np.array(track.center)
    assert track.is_stationary()
    tracker.update([(3, (240.0, 130.0))], 60 / FPS)  # 50 px jump for one frame
    assert tracker.get(3) is track
    assert (track.missed, track.rejections) == (1, 1)
    assert np.linalg.norm(np.array(track.center) - before) < 0.5
    assert not track.is_stationary()  # a rejected frame is not evidence of stillness
    for k in range(61, 65):
        tracker.update([(3, (200.0, 100.0) + rng.normal(0.0, SIGMA, 2))], k / FPS)
    assert (track.missed, track.rejections, track.serial) == (0, 0, 1)
    assert tracker.lost == []


def test_tag_that_really_moved_is_reinitialised():
    config = TrackerConfig(reinit_after_rejections=3)
    tracker = TagTracker(config)
    for k in range(30):
        tracker.update([(3, (200.0, 100.0))], k / FPS)
    old = tracker.get(3)
    for k in range(30, 32):
        tracker.update([(3, (400.0, 300.0))], k / FPS)
        assert tracker.get(3) is old and tracker.lost == []
    tracker.update([(3, (400.0, 300.0))], 32 / FPS)
    new = tracker.get(3)
    assert tracker.lost == [old] and old.end_reason == "relocated" and not old.alive
    assert new.serial == old.serial + 1 and new.center == (400.0, 300.0)
    assert not new.confirmed


def test_reinit_disabled_then_track_ends_by_misses():
    tracker = TagTracker(TrackerConfig(reinit_after_rejections=0, max_missed=4))
    for k in range(30):
        tracker.update([(3, (200.0, 100.0))], k / FPS)
    for k in range(30, 35):
        tracker.update([(3, (400.0, 300.0))], k / FPS)
    assert tracker.get(3) is None  # 5th rejected frame > max_missed = 4
    assert [tr.end_reason for tr in tracker.lost] == ["missed"]
    tracker.update([(3, (400.0, 300.0))], 35 / FPS)
    assert tracker.get(3).serial == 2


def test_track_loss_after_max_missed_and_reacquisition():
    tracker = TagTracker(TrackerConfig(max_missed=5))
    for k in range(20):
        tracker.update([(1, (50.0, 60.0)), (2, (300.0, 300.0))], k / FPS)
    first = tracker.get(1)
    for m in range(1, 6):  # survives max_missed frames, predicted only
        tracker.update([(2, (300.0, 300.0))], (19 + m) / FPS)
        assert tracker.get(1) is first and first.missed == m and tracker.lost == []
        assert first.last_time == pytest.approx((19 + m) / FPS)
        assert first.last_seen == pytest.approx(19 / FPS)
    tracker.update([(2, (300.0, 300.0))], 25 / FPS)
    assert tracker.get(1) is None
    assert tracker.lost == [first] and first.end_reason == "missed"
    assert [tr.tag_id for tr in tracker.tracks] == [2]
    tracker.update([(1, (55.0, 60.0)), (2, (300.0, 300.0))], 26 / FPS)
    again = tracker.get(1)
    assert again is not first and again.serial == 3 and again.hits == 1
    assert tracker.lost == []


def test_predict_does_not_mutate():
    *_, tracker = simulate((30.0, -10.0), 2, n=60)
    track = tracker.get(7)
    x0, p0 = track.state, track.covariance
    x, p = track.predict(track.last_time + 0.5)
    assert np.allclose(x[:2], x0[:2] + 0.5 * x0[2:])
    assert np.all(np.diag(p) > np.diag(p0))
    assert np.array_equal(track.state, x0) and np.array_equal(track.covariance, p0)
    x_same, _ = track.predict(track.last_time)
    assert np.allclose(x_same, x0)
    with pytest.raises(ValueError, match="backwards"):
        track.predict(track.last_time - 0.1)


def test_duplicate_id_uses_nearest_and_tuple_or_tag_id_detections():
    @dataclass
    class AprilDet:  # dt-apriltags names the id tag_id
        tag_id: int
        center: np.ndarray

    tracker = TagTracker()
    for k in range(10):
        tracker.update([AprilDet(4, np.array([100.0, 100.0]))], k / FPS)
    tracker.update([(4, [160.0, 100.0]), (4, [100.5, 100.0])], 10 / FPS)
    track = tracker.get(4)
    assert track.missed == 0 and abs(track.center[0] - 100.2) < 0.3
    assert track.id == 4


# --- bad inputs -----------------------------------------------------------------------------


def test_bad_timestamps_raise_and_leave_tracker_unchanged():
    tracker = TagTracker()
    tracker.update([(1, (1.0, 2.0))], 1.0)
    for bad in (1.0, 0.5, math.nan, math.inf):
        with pytest.raises(ValueError, match="timestamp"):
            tracker.update([(1, (1.0, 2.0))], bad)
    assert tracker.time == 1.0 and tracker.get(1).hits == 1


@pytest.mark.parametrize("det", [(1, (math.nan, 2.0)), (1, (1.0, 2.0, 3.0)), (1, "ab"), "tag",
                                 (1,)])
def test_bad_detections_raise(det):
    tracker = TagTracker()
    with pytest.raises(ValueError, match="detection"):
        tracker.update([(2, (5.0, 5.0)), det], 0.0)
    assert tracker.tracks == [] and tracker.time is None


@pytest.mark.parametrize("kwargs", [
    {"measurement_sigma_px": 0.0}, {"q_px2_s3": -1.0}, {"gate": math.nan},
    {"stationary_confidence": 1.0}, {"max_missed": -1}, {"min_hits": 0},
    {"reinit_after_rejections": -2},
])
def test_bad_config_raises(kwargs):
    with pytest.raises(ValueError, match="TrackerConfig"):
        TrackerConfig(**kwargs)
