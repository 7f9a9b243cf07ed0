"""Overlay drawing: new BGR images, inputs untouched, pixels changed where things are drawn."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from vision.bricks import detect_bricks, tag_exclusions
from vision.depth import DepthReading
from vision.detect import DetectorConfig, TagDetection, TagDetector
from vision.overlay import draw_bricks, draw_depth, draw_tags, draw_text, draw_tracks
from vision.render import Brick, Effects, PinholeCamera, Scene, Tag, overhead_pose, render
from vision.tracks import TagTracker

GREY = 128


def blank(shape=(120, 160, 3)) -> np.ndarray:
    return np.full(shape, GREY, np.uint8)


def tag(id_=3, center=(80.0, 60.0), half=20.0) -> TagDetection:
    u, v = center
    corners = ((u - half, v + half), (u + half, v + half), (u + half, v - half),
               (u - half, v - half))  # BL BR TR TL of an upright tag (v down)
    return TagDetection(id=id_, family="tag36h11", center=center, corners=corners,
                        decision_margin=50.0, hamming=0, timestamp=None, angle_deg=0.0)


def changed(a: np.ndarray, b: np.ndarray, u: float, v: float, r: int = 1) -> bool:
    """Whether any pixel within r of (u, v) differs between a and b."""
    iu, iv = int(round(u)), int(round(v))
    return bool(np.any(a[iv - r:iv + r + 1, iu - r:iu + r + 1]
                       != b[iv - r:iv + r + 1, iu - r:iu + r + 1]))


@cache
def scene_frame():
    r, t = overhead_pose((200, 0, 0), 500)
    cam = PinholeCamera(600, 600, 319.5, 239.5, 640, 480).with_pose(r, t)
    scene = Scene(tags=[Tag(0, 150, 150, 0), Tag(4, 150, -150, 30)],
                  bricks=[Brick("red", 250, -40, 20), Brick("white", 180, 60, 70),
                          Brick("black", 120, -60, -35)])
    img, truth, _ = render(scene, cam, Effects(noise_sigma=1.0))
    tags = TagDetector(DetectorConfig(quad_decimate=1.0)).detect(img)
    return img, truth, tags, detect_bricks(img, exclude_polygons=tag_exclusions(tags))


def check_new_image(fn, *args, **kwargs):
    """Call fn(img, ...) on a BGR and a grey image: new uint8 BGR results, inputs unchanged."""
    for img in (blank(), blank((120, 160)), blank((120, 160, 1))):
        before = img.copy()
        out = fn(img, *args, **kwargs)
        assert out.shape == (120, 160, 3) and out.dtype == np.uint8
        assert out is not img and not np.shares_memory(out, img)
        assert np.array_equal(img, before)
        yield out


def test_draw_tags_outline_corner0_centre_and_id():
    det = tag()
    for out in check_new_image(draw_tags, [det]):
        ref = blank()
        c = np.asarray(det.corners)
        for i in range(4):  # edge midpoints: the outline joins the corners in order
            m = (c[i] + c[(i + 1) % 4]) / 2
            assert changed(out, ref, *m), i
        u0, v0 = c[0]
        assert out[int(v0), int(u0), 2] > 200 and out[int(v0), int(u0), 0] < 80  # red dot
        assert changed(out, ref, *det.center)
        assert not changed(out, ref, 5, 5)


def test_draw_tags_is_sub_pixel():
    a = draw_tags(blank(), [tag(center=(80.0, 60.0))])
    b = draw_tags(blank(), [tag(center=(80.25, 60.0))])
    assert not np.array_equal(a, b)  # a quarter pixel shows (shift = 4 fractional bits)


def test_draw_tags_accepts_truth_dicts_and_skips_bad_points():
    img, truth, _, _ = scene_frame()
    out = draw_tags(img, truth["tags"])
    assert not np.array_equal(out, img)
    bad = {"id": 1, "center": (np.nan, 1.0), "corners": [(np.nan, 0)] * 4}
    assert np.array_equal(draw_tags(blank(), [bad]), blank())


def test_draw_tracks_arrow_and_stationary_flag():
    tracker = TagTracker()
    for k in range(6):  # tag 1 moves +30 px/s in u, tag 2 stays put
        tracks = tracker.update([(1, (40.0 + 3.0 * k, 40.0)), (2, (110.0, 80.0))], 0.1 * k)
    by_id = {t.id: t for t in tracks}
    assert not by_id[1].is_stationary() and by_id[2].is_stationary()
    for out in check_new_image(draw_tracks, tracks, arrow_s=1.0):
        ref = blank()
        u, v = by_id[1].center
        assert changed(out, ref, u + 20.0, v)  # the arrow, ~30 px long
        assert not changed(out, ref, u - 20.0, v)
        su, sv = by_id[2].center
        assert changed(out, ref, su + 5.0, sv)  # the ring
        assert out[int(sv), int(su) + 5, 1] > out[int(sv), int(su) + 5, 2]  # green = still


def test_draw_depth_value_and_no_depth():
    good = DepthReading(mm=412.0, valid=True, radius=1, n_valid=9)
    none = DepthReading(mm=None, valid=False, radius=15, n_valid=0)
    outs = [list(check_new_image(draw_depth, (60.5, 70.25), r)) for r in (good, none, None)]
    for out in (o for group in outs for o in group):
        assert changed(out, blank(), 60.5, 70.25)
    assert not np.array_equal(outs[0][0], outs[1][0])  # "412 mm" vs "no depth"
    assert np.array_equal(outs[1][0], outs[2][0])  # None reads as no depth
    assert np.array_equal(draw_depth(blank(), (np.nan, 1.0), good), blank())


def test_draw_bricks_on_detections():
    img, _, _, bricks = scene_frame()
    assert len(bricks) == 3
    before = img.copy()
    out = draw_bricks(img, bricks)
    assert np.array_equal(img, before) and out.shape == img.shape
    for b in bricks:
        for p in b.box:
            assert changed(out, img, *p)
        assert changed(out, img, *b.center)
    gray = draw_bricks(img[..., 1], bricks)
    assert gray.shape == img.shape


def test_draw_text_block_top_left():
    for out in check_new_image(draw_text, ["armsm", "3 tags, 2 bricks"]):
        assert out[:10, :40].mean() < GREY  # the darkened block
        assert np.array_equal(out[100:, 120:], blank()[100:, 120:])
    assert np.array_equal(draw_text(blank(), []), blank())
    assert draw_text(blank((10, 10)), ["a very long line that will not fit"]).shape == (10, 10, 3)


@pytest.mark.parametrize("fn", [draw_tags, draw_tracks, draw_bricks, draw_text])
@pytest.mark.parametrize(("image", "message"), [
    (np.zeros((4, 4, 3), np.float32), "uint8"),
    (np.zeros((0, 4), np.uint8), "empty"),
    (np.zeros((4, 4, 2), np.uint8), "shape"),
    ("frame.png", "numpy array"),
])
def test_bad_images_are_rejected(fn, image, message):
    with pytest.raises(ValueError, match=message):
        fn(image, [])
