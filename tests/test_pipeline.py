"""vision.pipeline.VisionStep on rendered sequences (vision.render, fixed seeds, 30 fps).

Most scenes: 320 x 240, f = 300 px, camera 180 mm straight above the table, so a tag on the table
is imaged at 300 / 180 = 1.67 px/mm (60 mm/s -> 100 px/s) and a 20 mm tag is 33 px wide. Looking
straight down, world -y is image +u and world -x is image +v. supersample=1: edges are aliased,
which only adds a small position-dependent bias to the detected centres. Renders are cached per
module (fixtures), each sequence is run through the pipeline once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

import hal
from vision.detect import DetectorConfig, TagDetector
from vision.pipeline import (
    DepthConfig,
    VisionConfig,
    VisionResult,
    VisionStep,
    merge_windows,
)
from vision.render import Effects, PinholeCamera, Scene, Tag, overhead_pose, render
from vision.tracks import TrackerConfig

REPO = Path(__file__).resolve().parents[1]
FPS = 30.0
W, H, F, HEIGHT_MM = 320, 240, 300.0, 180.0
CAM = PinholeCamera(F, F, (W - 1) / 2, (H - 1) / 2, W, H).with_pose(
    *overhead_pose((0, 0, 0), HEIGHT_MM))
PX_PER_MM = F / HEIGHT_MM


@dataclass
class Frame:
    image: np.ndarray
    t: float
    truth: dict
    depth: np.ndarray | None = None


def render_sequence(scene_at, n, *, noise=1.0, seed=0, camera=CAM, depth=False, holes=0.0):
    """``n`` frames of ``scene_at(t)`` (a Scene) at 30 fps, rendered with ``supersample=1``."""
    rng = np.random.default_rng(seed)
    eff = Effects(noise_sigma=noise, depth_holes=holes)
    out = []
    for i in range(n):
        t = i / FPS
        image, truth, dimg = render(scene_at(t), camera, eff, supersample=1, rng=rng, depth=depth)
        out.append(Frame(image, t, truth, dimg))
    return out


def run(frames, config=None) -> list[VisionResult]:
    step = VisionStep(config)
    return [step.step(f.image, f.t, f.depth) for f in frames]


def truth_center(frame, tag_id):
    return next(np.array(g["center"]) for g in frame.truth["tags"] if g["id"] == tag_id)


# --------------------------------------------------------------------- cached renders + runs

STATIC_IDS = (0, 1, 2, 4)
SLOW_ID, SLOW_PX_S = 9, 15.0  # just above the default stationary limit of 10 px/s


@pytest.fixture(scope="module")
def still_scene():
    """4 tags at rest and 1 creeping at 15 px/s, image noise 2 grey levels, 6 s."""
    scene = Scene(tags=[Tag(0, 35, 50, 10, 20), Tag(1, 35, -50, 60, 20), Tag(2, -35, 50, -30, 20),
                        Tag(4, -35, -50, 0, 20),
                        Tag(SLOW_ID, 0, 45, 0, 20, velocity_mm_s=(0, -SLOW_PX_S / PX_PER_MM))])
    frames = render_sequence(scene.at, 180, noise=2.0, seed=3)
    return frames, run(frames)


@pytest.fixture(scope="module")
def moving_scene():
    """Two tags at a constant 60 mm/s (100 px/s): A along +u, B diagonally; noise 1.5, 2 s."""
    scene = Scene(tags=[Tag(1, 40, 60, 0, 20, velocity_mm_s=(0, -60)),
                        Tag(2, -70, 50, 25, 20, velocity_mm_s=(36, -48))])
    frames = render_sequence(scene.at, 60, noise=1.5, seed=4)
    return frames, run(frames)


# --------------------------------------------------------------------- (a) smoothing


@pytest.mark.slow
def test_static_tag_filtered_jitter_at_least_3x_lower(still_scene):
    """Std over frames 30..179 of the raw detected centre vs the filtered track centre, per tag
    and axis, pooled as 1 / sqrt(mean(var_filtered / var_raw)) over 4 tags x 2 axes.

    The raw jitter here is only ~0.003-0.01 px (noise 2 grey levels on a 33 px tag); the filter's
    smoothing does not depend on its size (the gain depends on q / R only). Measured here 4.3
    (seeds 0-7: 3.4 to 4.3; the std of a slowly wandering filtered centre over 5 s is itself
    noisy); steady-state theory for white noise 3.4.
    """
    frames, results = still_scene
    warm = 30
    ratios = []
    for tag_id in STATIC_IDS:
        raw = np.array([next(d.center for d in r.detections if d.id == tag_id)
                        for r in results[warm:]])
        fil = np.array([r.track(tag_id).center for r in results[warm:]])
        ratios.append(fil.var(axis=0) / raw.var(axis=0))
    pooled = 1.0 / math.sqrt(np.mean(ratios))
    assert pooled >= 3.0, (pooled, ratios)


# --------------------------------------------------------------------- (b) lag


@pytest.mark.slow
def test_constant_velocity_steady_state_error_bounded(moving_scene):
    """After 0.5 s, |track centre - true centre| < 0.3 px (measured max ~0.1) at 100 px/s: the
    constant-velocity model has no steady-state lag; the velocity is within 2 % of the truth."""
    frames, results = moving_scene
    expected_v = {1: (60 * PX_PER_MM, 0.0), 2: (48 * PX_PER_MM, -36 * PX_PER_MM)}
    errors = []
    for frame, res in zip(frames[15:], results[15:], strict=True):
        assert {tr.tag_id for tr in res.tracks} == {1, 2}
        for tr in res.tracks:
            errors.append(np.hypot(*(np.array(tr.center) - truth_center(frame, tr.tag_id))))
            v = np.array(expected_v[tr.tag_id])
            assert np.hypot(*(np.array(tr.velocity) - v)) < 0.02 * np.hypot(*v)
    assert max(errors) < 0.3, max(errors)
    # the ROI windows were used (tracks held, no misses): 1 full pass in 10 after the first
    reasons = [r.diagnostics.reason for r in results]
    assert reasons[0] == "no_tracks" and reasons.count("roi") >= 50


# --------------------------------------------------------------------- (c) stationarity


@pytest.mark.slow
def test_tag_at_rest_becomes_stationary_quickly_and_slow_tag_never(still_scene):
    """At rest: stationary from the 12th frame (0.37 s; bound here 0.5 s) and every frame after.
    A tag creeping at 15 px/s (9 mm/s) is never stationary in 6 s."""
    _, results = still_scene
    bound = int(0.5 * FPS)
    for tag_id in STATIC_IDS:
        still = [bool(r.track(tag_id) and r.track(tag_id).stationary) for r in results]
        first = still.index(True)
        assert first <= bound, (tag_id, first)
        assert all(still[first:]), tag_id
    slow = [r.track(SLOW_ID) for r in results]
    assert all(tr is not None for tr in slow[2:])
    assert not any(tr.stationary for tr in slow if tr is not None)
    assert abs(slow[-1].speed - SLOW_PX_S) < 1.0


# --------------------------------------------------------------------- (d) loss, re-acquisition

HIDE = range(10, 25)  # frames without tag 3


@pytest.fixture(scope="module")
def loss_scene():
    """Tag 3 at rest, removed from the scene for frames 10..24; tag 6 runs off the right edge at
    100 px/s."""
    def scene_at(t):
        tags = [Tag(6, -30, -20 - 60 * t, 0, 20)]
        if round(t * FPS) not in HIDE:
            tags.append(Tag(3, 30, 30, 20, 20))
        return Scene(tags=tags)

    frames = render_sequence(scene_at, 50, noise=1.5, seed=5)
    return frames, run(frames)


@pytest.mark.slow
def test_hidden_tag_track_ends_after_max_missed_and_new_track_on_return(loss_scene):
    _, results = loss_scene
    max_missed = TrackerConfig().max_missed
    serial_before = results[HIDE.start - 1].track(3).serial
    end = HIDE.start + max_missed  # missed frames HIDE.start .. end: max_missed + 1 of them
    for i in range(HIDE.start, end):
        assert results[i].track(3).serial == serial_before
        assert results[i].track(3).missed == i - HIDE.start + 1
    lost = [tr for tr in results[end].lost if tr.tag_id == 3]
    assert len(lost) == 1 and lost[0].serial == serial_before and lost[0].end_reason == "missed"
    assert all(r.track(3) is None for r in results[end:HIDE.stop + 2])
    assert all(r.diagnostics.full_frame for r in results[HIDE.start + 1:end + 1])
    # back from frame HIDE.stop; tag 6 is tracked meanwhile, so windows are searched and tag 3 is
    # found by the next full pass: within full_frame_every frames (here 6 frames late)
    found = next(i for i, r in enumerate(results) if i >= HIDE.stop
                 and any(d.id == 3 for d in r.detections))
    assert found <= HIDE.stop + VisionConfig().full_frame_every - 1
    assert all(any(d.id == 3 for d in r.detections) for r in results[found:])
    min_hits = TrackerConfig().min_hits
    back = results[found + min_hits - 1].track(3)
    assert back is not None and back.serial != serial_before and back.hits == min_hits


@pytest.mark.slow
def test_tag_leaving_the_image_ends_its_track(loss_scene):
    frames, results = loss_scene
    seen = [i for i, r in enumerate(results) if any(d.id == 6 for d in r.detections)]
    last = seen[-1]
    assert seen == list(range(last + 1))  # seen until it reached the edge, then never again
    assert not next(g for g in frames[last + 1].truth["tags"] if g["id"] == 6)["visible"]
    end = last + TrackerConfig().max_missed + 1
    assert [tr.end_reason for tr in results[end].lost if tr.tag_id == 6] == ["missed"]
    assert all(r.track(6) is not None for r in results[2:end])
    assert all(r.track(6) is None for r in results[end:])


# --------------------------------------------------------------------- (e) ROI vs full frame

W2, H2, F2, HEIGHT2 = 640, 480, 600.0, 360.0  # also 1.67 px/mm


def _roi_scene_at(t):
    """Three tags at 640 x 480: A at 100 px/s along +u, B diagonally at 75 px/s, C at 100 px/s
    along -u that turns back at t = 1 s (its prediction is then wrong for a few frames, and the
    tracker gates its detections out until it relocates the track)."""
    yc = 60 - 60 * (t if t < 1 else 2 - t)
    return Scene(tags=[Tag(1, 90, 100 - 60 * t, 10, 30),
                       Tag(2, -80 + 20 * t, -100 + 40 * t, 35, 25), Tag(3, 0, yc, -20, 30)])


@pytest.fixture(scope="module")
def roi_vs_full():
    cam = PinholeCamera(F2, F2, (W2 - 1) / 2, (H2 - 1) / 2, W2, H2).with_pose(
        *overhead_pose((0, 0, 0), HEIGHT2))
    frames = render_sequence(_roi_scene_at, 60, noise=1.5, seed=6, camera=cam)
    frames = frames[:45] + frames[48:]  # 3 dropped frames: one dt of 0.133 s
    full = run(frames, VisionConfig(roi_tracking=False))
    crop = run(frames, VisionConfig(roi_method="crop"))  # the default
    mask = run(frames, VisionConfig(roi_method="mask"))
    return frames, full, crop, mask


@pytest.mark.slow
def test_roi_mask_method_is_bit_identical_to_full_frame(roi_vs_full):
    """The mask method: the same detections, float for float, hence the same tracks."""
    _, full, _, mask = roi_vs_full
    for a, b in zip(full, mask, strict=True):
        assert a.detections == b.detections  # every field
        assert [(t.tag_id, t.serial, t.center) for t in a.tracks] == [
            (t.tag_id, t.serial, t.center) for t in b.tracks]
    assert all(len(r.detections) == 3 for r in full)  # every tag found in every frame
    # ... and the windows really were used, covering a small part of the image
    roi_frames = [r for r in mask if not r.diagnostics.full_frame]
    assert len(roi_frames) >= 0.8 * len(mask)
    assert np.mean([r.diagnostics.searched_fraction for r in roi_frames]) < 0.3
    assert all(r.diagnostics.reason == "roi_off" for r in full)
    # tag 3's turn: the tracker gated out its detections (then relocated the track), the next
    # frames searched windows around its prediction and its latest detection, and found it
    gated = [i for i, r in enumerate(mask) if r.track(3) and r.track(3).missed
             and any(d.id == 3 for d in r.detections)]
    assert gated
    for i in gated:
        nxt = mask[i + 1]
        assert not nxt.diagnostics.full_frame and any(d.id == 3 for d in nxt.detections)


@pytest.mark.slow
def test_roi_crop_method_same_ids_centres_within_005_px(roi_vs_full):
    """Same ids in every frame, centres and corners within 0.05 px, hence the same tracks.

    Measured here <= 5e-5 px (float32 rounding in the C library on crop-relative coordinates).
    On other tags a crop can make the library pick other edge points: corners ~0.15 px, centres
    ~0.05 px off (seen in benchmarks/bench_vision.py on an axis-aligned static tag)."""
    frames, full, roi, _ = roi_vs_full
    worst = 0.0
    for i, (a, b) in enumerate(zip(full, roi, strict=True)):
        assert [d.id for d in a.detections] == [d.id for d in b.detections], i
        for da, db in zip(a.detections, b.detections, strict=True):
            worst = max(worst, float(np.abs(np.subtract(da.center, db.center)).max()),
                        float(np.abs(da.corners_array() - db.corners_array()).max()))
        assert [(t.tag_id, t.serial) for t in a.tracks] == [(t.tag_id, t.serial) for t in b.tracks]
        for ta, tb in zip(a.tracks, b.tracks, strict=True):
            assert np.abs(np.subtract(ta.center, tb.center)).max() < 0.05
    assert worst < 0.05, worst
    assert sum(not r.diagnostics.full_frame for r in roi) >= 0.8 * len(roi)


@pytest.mark.slow
def test_roi_windows_hold_the_tags_with_margin(roi_vs_full):
    """Every detected tag lies >= 8 * quad_decimate px inside a searched window (whole image
    edges excepted), the condition for the detector to see the same pixels around it as in the
    full frame. Both methods search the same windows (up to the crop's tiny centre changes)."""
    _, _, crop, mask = roi_vs_full
    need = 8 * DetectorConfig().quad_decimate
    for r in crop + mask:
        for d in r.detections:
            c = d.corners_array()
            lo, hi = c.min(axis=0), c.max(axis=0)
            inside = [w for w in r.diagnostics.rois
                      if w[0] <= d.center[0] < w[2] and w[1] <= d.center[1] < w[3]]
            assert len(inside) == 1
            x0, y0, x1, y1 = inside[0]
            assert x0 == 0 or lo[0] - x0 >= need
            assert y0 == 0 or lo[1] - y0 >= need
            assert x1 == W2 or x1 - hi[0] >= need
            assert y1 == H2 or y1 - hi[1] >= need
    # after the 3 dropped frames (dt = 0.133 s instead of 0.033 s) the windows are wider
    before, after = mask[44].diagnostics, mask[45].diagnostics
    assert before.reason == after.reason == "roi"
    assert after.searched_fraction > before.searched_fraction * 1.2


def test_merge_windows():
    assert merge_windows([(0, 0, 10, 10), (5, 5, 20, 20), (30, 0, 40, 5)]) == [
        (0, 0, 20, 20), (30, 0, 40, 5)]
    # a merge can create a new overlap: chains collapse into one box
    assert merge_windows([(0, 0, 10, 10), (20, 0, 30, 10), (8, 8, 22, 12)]) == [(0, 0, 30, 12)]
    assert merge_windows([(0, 0, 10, 10), (10, 0, 20, 10)]) == [(0, 0, 10, 10), (10, 0, 20, 10)]


# --------------------------------------------------------------------- (f) depth


@pytest.fixture(scope="module")
def depth_frames():
    """Tag 2 on the table (180 mm from the camera), tag 7 raised 30 mm (150 mm); 5 % holes."""
    scene = Scene(tags=[Tag(2, 30, 40, 0, 20), Tag(7, -30, -40, 30, 20, z_mm=30.0)])
    return render_sequence(scene.at, 8, noise=1.0, seed=7, depth=True, holes=0.05)


def test_depth_readings_through_the_pipeline(depth_frames):
    assert np.mean(depth_frames[0].depth == 0) == pytest.approx(0.05, abs=0.01)
    results = run(depth_frames)
    expected = {2: HEIGHT_MM, 7: HEIGHT_MM - 30.0}
    for r in results[2:]:
        assert {tr.tag_id for tr in r.tracks} == {2, 7}
        for tr in r.tracks:
            assert tr.depth is not None and tr.depth.valid
            assert tr.depth.mm == pytest.approx(expected[tr.tag_id], abs=1.0)
    # float32 metres (REP 118 32FC1) with scale_mm=1000 read the same
    cfg = VisionConfig(depth=DepthConfig(scale_mm=1000.0))
    metres = [replace(f, depth=f.depth.astype(np.float32) / 1000.0) for f in depth_frames]
    for a, b in zip(results, run(metres, cfg), strict=True):
        assert [t.depth.mm for t in a.tracks] == pytest.approx([t.depth.mm for t in b.tracks])
    # no depth image -> no readings
    no_depth = [replace(f, depth=None) for f in depth_frames[:4]]
    assert all(tr.depth is None for tr in run(no_depth)[-1].tracks)


def test_depth_hole_under_a_track_is_an_invalid_reading(depth_frames):
    step = VisionStep()
    for f in depth_frames:
        u, v = truth_center(f, 7)
        holed = f.depth.copy()
        holed[int(v) - 25:int(v) + 26, int(u) - 25:int(u) + 26] = 0
        res = step.step(f.image, f.t, holed)
    assert res.track(7).depth.valid is False and res.track(7).depth.mm is None
    assert res.track(2).depth.valid


# --------------------------------------------------------------------- (g) bad input


def test_bad_input_raises_clear_value_errors(depth_frames):
    f = depth_frames[0]
    step = VisionStep()
    with pytest.raises(ValueError, match="uint8"):
        step.step(f.image.astype(np.float32), 0.0)
    with pytest.raises(ValueError, match="None"):
        step.step(None, 0.0)
    with pytest.raises(ValueError, match="shape"):
        step.step(np.zeros((10, 10, 4), np.uint8), 0.0)
    with pytest.raises(ValueError, match="finite"):
        step.step(f.image, float("nan"))
    with pytest.raises(ValueError, match="depth.*dtype"):
        step.step(f.image, 0.0, f.depth.astype(np.int32))
    with pytest.raises(ValueError, match="depth shape"):
        step.step(f.image, 0.0, f.depth[:100])
    assert step.step(f.image, 0.5).diagnostics.frame == 0  # nothing above changed the state
    with pytest.raises(ValueError, match="increase"):
        step.step(f.image, 0.5)
    with pytest.raises(ValueError, match="increase"):
        step.step(f.image, 0.4)
    assert step.step(f.image, 0.6).diagnostics.frame == 1


@pytest.mark.parametrize("kwargs, match", [
    ({"full_frame_every": 0}, "full_frame_every"),
    ({"roi_margin_px": -1.0}, "roi_margin_px"),
    ({"roi_margin_sigma": -1.0}, "roi_margin_sigma"),
    ({"roi_max_area_fraction": 0.0}, "roi_max_area_fraction"),
    ({"roi_method": "pad"}, "roi_method"),
    ({"camera": (300, 300, 160, 120)}, "both"),
    ({"camera": (300, 300, 160), "tag_size_mm": 20.0}, "fx, fy, cx, cy"),
    ({"camera": (300, 300, 160, 120), "tag_size_mm": -1.0}, "tag_size_mm"),
])
def test_bad_config_raises(kwargs, match):
    with pytest.raises(ValueError, match=match):
        VisionConfig(**kwargs)


def test_fixed_margin_is_at_least_8_times_decimate():
    assert VisionConfig().roi_fixed_margin_px == 24.0
    assert VisionConfig(roi_margin_px=0.0).roi_fixed_margin_px == 16.0
    cfg = VisionConfig(detector=DetectorConfig(quad_decimate=4.0))
    assert cfg.roi_fixed_margin_px == 32.0


def test_poses_and_timer():
    """With camera intrinsics and a tag size, detections carry poses (mm, camera frame);
    ``timer`` fills the detection time."""
    scene = Scene(tags=[Tag(5, 0, 0, 0, 20)])
    frames = render_sequence(scene.at, 2, noise=0.0)
    ticks = iter(range(100))
    step = VisionStep(VisionConfig(camera=(F, F, CAM.cx, CAM.cy), tag_size_mm=20.0),
                      timer=lambda: float(next(ticks)))
    res = [step.step(f.image, f.t) for f in frames][-1]
    assert res.diagnostics.detect_s == 1.0
    assert res.diagnostics.reason == "roi"  # the pose from a crop ...
    (det,) = res.detections
    (ref,) = TagDetector().detect(frames[-1].image, camera=(F, F, CAM.cx, CAM.cy),
                                  tag_size_mm=20.0)
    # the crop changes the C library's corners by ~0.005 px here (image-size dependence, see
    # TagDetector.detect), which moves this small tag's pose by ~0.1 mm / 0.2 degrees
    assert np.abs(np.subtract(det.center, ref.center)).max() < 0.05
    assert np.allclose(det.pose.t_mm, ref.pose.t_mm, atol=0.5)
    assert np.allclose(det.pose.R, ref.pose.R, atol=0.01)
    # a 33 px tag rendered without anti-aliasing: its pose is ~2 % off in depth (176 mm)
    assert det.pose.t_mm[2] == pytest.approx(HEIGHT_MM, rel=0.03)
    assert VisionStep().step(frames[0].image, 0.0).diagnostics.detect_s is None


# --------------------------------------------------------------------- recorded fixture


def test_recorded_moving_tag_tracks_follow_the_truth():
    """``fixtures/recorded/moving_tag`` (JPEG, noise 1.5, a 25 mm tag on a block sliding at
    22 mm/s = 41 px/s, 260 mm from the camera): with min_hits=1 every frame has a track; its
    centre is within 0.15 px of the recorded truth on every frame (measured max 0.07 px);
    depth at the centre is 260 +- 2 mm (measured 260 on every frame)."""
    config = VisionConfig(tracker=TrackerConfig(min_hits=1))
    step = VisionStep(config)
    n = 0
    with hal.open_camera(f"recorded://{REPO / 'fixtures/recorded/moving_tag'}") as cam:
        for frame in cam:
            res = step.step(frame.image, frame.timestamp, frame.depth)
            (tr,) = res.tracks
            (truth,) = frame.truth["tags"]
            assert tr.tag_id == truth["id"] == 5
            err = float(np.hypot(*(np.array(tr.center) - truth["center"])))
            assert err < 0.15, (frame.index, err)
            assert tr.depth.valid and tr.depth.mm == pytest.approx(260.0, abs=2.0)
            n += 1
    assert n == 30
