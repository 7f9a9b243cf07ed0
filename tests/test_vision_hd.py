"""Faster vision step (issue 15): ROI planning that falls back early, the closed-form tracker, the
batched depth reads and the aruco candidate search, on small rendered frames (320 x 240, f = 300
px, camera 180 mm above the table: 1.67 px/mm, 20 mm tags are 33 px; fixed seeds, 30 fps)."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

import vision.pipeline as pipeline
from vision.depth import depth_at
from vision.detect import ARUCO_TO_APRILTAG, DetectorConfig, TagDetector, find_candidates
from vision.pipeline import VisionConfig, VisionStep, merge_windows
from vision.render import Effects, PinholeCamera, Scene, Tag, overhead_pose, render
from vision.tracks import H, TagTracker, TrackerConfig, process_noise, transition_matrix

FPS = 30.0
W, HT, F = 320, 240, 300.0
CAM = PinholeCamera(F, F, (W - 1) / 2, (HT - 1) / 2, W, HT).with_pose(
    *overhead_pose((0, 0, 0), 180.0))


def grid(n_rows: int, n_cols: int, t: float, size: float = 20.0) -> Scene:
    """Tags on a grid over the view (world y across the image, x up it), drifting 30 mm/s."""
    tags = []
    for r in range(n_rows):
        for c in range(n_cols):
            x = (r + 0.5) / n_rows * 110 - 55 + 30 * t
            y = (c + 0.5) / n_cols * 160 - 80
            tags.append(Tag(r * n_cols + c, x, y, 15 * (r * n_cols + c) + 20 * t, size))
    return Scene(tags=tags)


def frames(scene_at, n, noise=1.0, seed=0, depth=False, supersample=1):
    rng = np.random.default_rng(seed)
    eff = Effects(noise_sigma=noise, depth_holes=0.05 if depth else 0.0)
    return [(i / FPS,) + render(scene_at(i / FPS), CAM, eff, supersample=supersample, rng=rng,
                                depth=depth) for i in range(n)]


@pytest.fixture(scope="module")
def two_tags():
    return frames(lambda t: Scene(tags=[Tag(3, 20 + 30 * t, -40, 10, 20),
                                        Tag(8, -25, 35 - 30 * t, -35, 20)]), 14, seed=1)


@pytest.fixture(scope="module")
def crowded():
    return frames(lambda t: grid(3, 4, t), 8, seed=2)


def _same(a, b):
    assert [(d.id, d.center, d.corners) for d in a] == [(d.id, d.center, d.corners) for d in b]


# --- ROI planning ---------------------------------------------------------------------------


def test_roi_step_finds_exactly_the_full_frame_detections(two_tags):
    """The mask method: float for float (the default crop method: tests/test_pipeline.py)."""
    off = VisionStep(VisionConfig(roi_tracking=False))
    roi = VisionStep(VisionConfig(roi_method="mask"))
    reasons = []
    for t, img, _, _ in two_tags:
        a, b = off.step(img, t), roi.step(img, t)
        _same(a.detections, b.detections)
        assert len(a.detections) == 2
        reasons.append(b.diagnostics.reason)
    # windows once the young tracks' velocity uncertainty has shrunk them (first frames: full
    # passes; later the two tags' windows meet and are merged, over half the image)
    assert reasons[3:10] == ["roi"] * 7, reasons


def test_crowded_view_falls_back_before_merging_windows(crowded, monkeypatch):
    def refuse(_):
        raise AssertionError("windows merged although they cover most of the image")

    step = VisionStep(VisionConfig(roi_max_area_fraction=0.5, roi_method="mask"))
    full = VisionStep(VisionConfig(roi_tracking=False))
    monkeypatch.setattr(pipeline, "merge_windows", refuse)
    reasons = []
    for t, img, _, _ in crowded:
        res = step.step(img, t)
        _same(res.detections, full.step(img, t).detections)
        reasons.append(res.diagnostics.reason)
        assert res.diagnostics.full_frame
    assert reasons[0] == "no_tracks" and set(reasons[1:]) == {"roi_area"}


def test_too_many_windows_make_the_crop_method_search_the_full_frame():
    """Each crop is a detector call of its own: above ``roi_max_windows`` windows one full pass
    is made instead (the mask method makes one call whatever their number)."""
    crop = VisionStep(VisionConfig(roi_max_area_fraction=1.0, roi_max_windows=4))
    mask = VisionStep(VisionConfig(roi_max_area_fraction=1.0, roi_max_windows=4,
                                   roi_method="mask"))
    full = VisionStep(VisionConfig(roi_tracking=False))
    cam = PinholeCamera(600.0, 600.0, 319.5, 239.5, 640, 480).with_pose(
        *overhead_pose((0, 0, 0), 180.0))  # 3.3 px/mm: six 12 mm tags, windows apart
    rng = np.random.default_rng(4)
    seen = []
    for i in range(12):
        t = i / FPS
        img = render(grid(2, 3, t, 12.0), cam, Effects(noise_sigma=1.0), supersample=1,
                     rng=rng)[0]
        a, b, ref = crop.step(img, t), mask.step(img, t), full.step(img, t)
        assert {d.id for d in a.detections} == {d.id for d in b.detections} == {
            d.id for d in ref.detections}
        if a.diagnostics.full_frame:
            _same(ref.detections, a.detections)
        else:
            assert len(a.diagnostics.rois) <= 4
        seen.append((a.diagnostics.reason, b.diagnostics.reason, len(b.diagnostics.rois)))
    assert ("roi_windows", "roi") in {(x, y) for x, y, n in seen if n > 4}, seen
    with pytest.raises(ValueError, match="roi_max_windows"):
        VisionConfig(roi_max_windows=0)


def test_a_planning_that_keeps_giving_up_backs_off(monkeypatch):
    """Twelve tags over most of the view: the windows never do. After three plannings in a row
    gave up, the next are made 1, 2, 4, 8 frames apart (at most full_frame_every - 1), every
    frame a full pass with the same detections as ROI tracking off; once a tag has left the view
    and its track ended, the count starts again."""
    from vision.tracks import TagTrack

    planned = []
    window = TagTrack.predicted_window
    monkeypatch.setattr(TagTrack, "predicted_window",
                        lambda self, t: (planned.append(t), window(self, t))[1])
    step = VisionStep(VisionConfig(roi_max_area_fraction=0.5, full_frame_every=6))
    full = VisionStep(VisionConfig(roi_tracking=False))

    def scene(t):  # tag 11 leaves at frame 12
        s = grid(3, 4, min(t, 0.7), 20.0)
        return s if t < 12 / FPS else Scene(tags=[tag for tag in s.tags if tag.id != 11])

    reasons, made = [], []
    for i, (t, img, _, _) in enumerate(frames(scene, 32, seed=5)):
        res = step.step(img, t)
        _same(res.detections, full.step(img, t).detections)
        assert res.diagnostics.full_frame
        if t in planned:
            made.append(i)
        reasons.append(res.diagnostics.reason)
    # frame 0: no tracks; 1-3 give up and plan on the next frame; then 1, 2, 4 frames are left
    # out; 12-22: tag 11 not found, so 13-22 are full passes before any planning; its track
    # ends in 22 (11 misses), 23 is a full pass for it, and from 24 on it all begins again
    assert made == [1, 2, 3, 4, 6, 9, 24, 25, 26, 27, 29], (made, reasons)
    assert reasons[13:23] == ["track_missed"] * 10 and reasons[23] == "track_lost", reasons
    assert {r for i, r in enumerate(reasons) if i and not 13 <= i <= 23} == {"roi_area"}


def test_crowded_view_with_a_large_area_limit_searches_merged_windows(crowded):
    step = VisionStep(VisionConfig(roi_max_area_fraction=1.0, roi_method="mask"))
    full = VisionStep(VisionConfig(roi_tracking=False))
    for t, img, _, _ in crowded:
        res = step.step(img, t)
        _same(res.detections, full.step(img, t).detections)
    assert res.diagnostics.reason == "roi"
    rois = res.diagnostics.rois
    assert all(not (a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3])
               for i, a in enumerate(rois) for b in rois[i + 1:])


def _merge_pairwise(windows):
    """The original definition: merge any overlapping pair until none is left."""
    out = list(windows)
    merged = True
    while merged:
        merged = False
        for i in range(len(out)):
            for j in range(i + 1, len(out)):
                a, b = out[i], out[j]
                if a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]:
                    out[i] = (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]),
                              max(a[3], b[3]))
                    del out[j]
                    merged = True
                    break
            if merged:
                break
    return sorted(out, key=lambda w: (w[1], w[0]))


@pytest.mark.parametrize("seed", range(6))
def test_merge_windows_equals_pairwise_merging(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 40))
    xy = rng.integers(0, 600, (n, 2))
    wh = rng.integers(1, 90, (n, 2))
    boxes = [(int(x), int(y), int(x + w), int(y + h)) for (x, y), (w, h) in zip(xy, wh,
                                                                              strict=True)]
    assert merge_windows(boxes) == _merge_pairwise(boxes)


# --- tracker: the scalar reads == the matrix forms -----------------------------------------


def test_the_trackers_scalar_reads_equal_the_matrix_forms():
    """The gate's d^2, the predicted window (centre, largest position std, speed) and the
    filterpy filter under them agree with the matrix forms of the module's F, H, Q, R."""
    cfg = TrackerConfig()
    rng = np.random.default_rng(4)
    tracker = TagTracker(cfg)
    kf = KalmanFilter(dim_x=4, dim_z=2)
    z, t = np.array([100.0, 50.0]), 0.0
    tracker.update([(1, tuple(z))], t)
    s2 = cfg.measurement_sigma_px ** 2
    kf.x = np.array([[z[0]], [z[1]], [0.0], [0.0]])
    kf.P = np.diag([s2, s2, cfg.initial_velocity_sigma_px_s ** 2,
                    cfg.initial_velocity_sigma_px_s ** 2])
    kf.H, kf.R = H.copy(), np.eye(2) * s2
    for _ in range(80):
        dt = float(rng.uniform(1 / 60, 1 / 10))
        t += dt
        z = z + np.array([60.0, -30.0]) * dt + rng.normal(0.0, 0.4, 2)
        track = tracker.get(1)
        x_pred, p_pred = track.predict(t)
        u, v, sigma, speed = track.predicted_window(t)
        assert np.allclose((u, v), x_pred[:2]) and speed == pytest.approx(
            float(np.hypot(*track.velocity)))
        assert sigma == pytest.approx(float(np.sqrt(np.linalg.eigvalsh(p_pred[:2, :2]).max())))
        kf.predict(F=transition_matrix(dt), Q=process_noise(dt, cfg.q_px2_s3))
        assert np.allclose(x_pred, kf.x[:, 0], atol=1e-9) and np.allclose(p_pred, kf.P)
        tracker.update([(1, (float(z[0]), float(z[1])))], t)
        kf.update(z.reshape(2, 1))
        y = z.reshape(2, 1) + rng.normal(0.0, 3.0, (2, 1)) - H @ kf.x  # a next measurement
        d2 = float((y.T @ np.linalg.solve(H @ kf.P @ H.T + kf.R, y))[0, 0])
        assert track.innovation_distance_sq((H @ kf.x + y)[:, 0]) == pytest.approx(d2, rel=1e-9)
        assert np.allclose(track.state, kf.x[:, 0], atol=1e-9)
        assert np.allclose(track.covariance, kf.P, rtol=1e-9, atol=1e-12)


# --- depth: batched reads == depth_at -------------------------------------------------------


def test_batched_depth_reads_equal_depth_at():
    scene = lambda t: Scene(tags=[Tag(k, x, y, 0, 20) for k, (x, y) in enumerate(  # noqa: E731
        [(0, 0), (40, -60), (-50, 70), (-66, -93), (66, 90)])])
    seq = frames(scene, 5, depth=True, seed=3)
    step = VisionStep()
    checked = 0
    for t, img, _, dimg in seq:
        dimg = dimg.copy()
        dimg[110:130, 150:170] = 0  # a hole under tag 0: its window has to grow
        res = step.step(img, t, dimg)
        for tr in res.tracks:
            u, v = tr.center
            want = depth_at(dimg, u, v)
            assert tr.depth == want
            checked += 1
    assert checked >= 5


# --- the candidate search -------------------------------------------------------------------


def test_candidate_corners_follow_the_apriltag_order_and_pixel_centres():
    """OpenCV's quads, mapped to our order and convention, sit on the library's corners: a wrong
    order would put them a tag edge away, a half-pixel convention slip would show as a mean
    offset of 0.5 px."""
    scene = Scene(tags=[Tag(5, 10, -30, 27, 30), Tag(17, -30, 40, -110, 30)])
    img, _, _ = render(scene, CAM, Effects(), supersample=3)
    gray = img[:, :, 1].copy()
    dets = {d.id: d for d in TagDetector(quad_decimate=1.0).detect(gray)}
    for decimate in (1, 2):
        cands = {c.id: np.asarray(c.corners) for c in find_candidates(gray, decimate)
                 if c.id is not None}
        assert cands.keys() == dets.keys() == {5, 17}
        diffs = np.concatenate([cands[k] - dets[k].corners_array() for k in dets])
        # aruco's unrefined corners scatter by about a pixel; their mean offset does not
        assert np.abs(diffs).max() < 1.5 * decimate
        assert np.abs(diffs.mean(axis=0)).max() < 0.25, diffs.mean(axis=0)
    assert ARUCO_TO_APRILTAG == (1, 0, 3, 2)


def test_candidate_search_finds_the_full_frame_tags_with_the_library_corners(crowded):
    full = TagDetector(DetectorConfig())
    cand = TagDetector(DetectorConfig(candidates="aruco"))
    for _, img, _, _ in crowded[:3]:
        a, b = full.detect(img), cand.detect(img)
        assert [d.id for d in a] == [d.id for d in b] == list(range(12))
        for x, y in zip(a, b, strict=True):
            assert np.abs(x.corners_array() - y.corners_array()).max() < 0.2
            assert x.decision_margin == pytest.approx(y.decision_margin, abs=5.0)


def test_candidate_search_in_the_vision_step(two_tags):
    off = VisionStep(VisionConfig(roi_tracking=False))
    step = VisionStep(VisionConfig(detector=DetectorConfig(candidates="aruco")))
    for t, img, _, _ in two_tags:
        a, b = off.step(img, t), step.step(img, t)
        assert [d.id for d in a.detections] == [d.id for d in b.detections] == [3, 8]
    assert [tr.tag_id for tr in b.tracks] == [3, 8]


def test_candidate_search_on_a_blank_or_tiny_image_finds_nothing():
    cand = TagDetector(DetectorConfig(candidates="aruco"))
    assert cand.detect(np.full((240, 320), 128, np.uint8)) == []
    assert cand.detect(np.zeros((6, 9), np.uint8)) == []


@pytest.mark.parametrize("kwargs, words", [
    ({"candidates": "fast"}, "candidates must be"),
    ({"candidates": "aruco", "family": "tag25h9"}, "needs family 'tag36h11'"),
    ({"candidate_decimate": 0}, "candidate_decimate"),
    ({"candidate_decimate": 1.5}, "candidate_decimate"),
    ({"candidate_decimate": True}, "candidate_decimate"),
    ({"candidate_window_px": 2}, "candidate_window_px"),
])
def test_bad_candidate_settings_raise(kwargs, words):
    with pytest.raises(ValueError, match=words):
        DetectorConfig(**kwargs)
