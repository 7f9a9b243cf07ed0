"""Brick detection against the renderer's exact ground truth.

Scenes: the seed's red, white and black bricks, tag 0 (origin), tag 4 and the drop tags 1-3 on a
table, seen from 500 mm (1.2 px/mm at f = 600 px) straight down and tilted 15 degrees, with
Gaussian noise (sigma 2 grey levels) and mild blur (sigma 0.7 px), on the renderer's warm grey
table and on a neutral mid-grey one.

Accuracy. A detection measures the visible blob of its colour. For red and black that is the
brick's silhouette (top plus visible side faces, all of one colour), so its centre is off the
top-face centre (the truth) by the parallax of the side faces: up to ~4 px here (15 mm tall
bricks up to ~200 mm off the optical axis, 15 degree tilt). Instead of a loose tolerance against
the top face, ``expected_blob`` computes the blob honestly: the convex hull of the projected
corners of the visible faces whose rendered colour passes the colour's HSV thresholds, and its
minimum-area rectangle. The detection must lie within ``CENTER_TOL_PX`` of that (binary-mask
quantisation, blur and noise), and within the parallax + ``CENTER_TOL_PX`` of the truth. For
white bricks only the top face is bright enough, so the expected blob *is* the top face.
Angles: the long side's direction within ``ANGLE_TOL_DEG`` of the top face's (mod 180).
"""

from __future__ import annotations

import math
from dataclasses import replace
from functools import cache

import cv2
import numpy as np
import pytest
import yaml

from vision.bricks import (
    BrickColor,
    BrickConfig,
    BrickDetection,
    config_from_dict,
    config_to_dict,
    default_config,
    detect_bricks,
    table_brightness,
    tag_exclusion_polygon,
    tag_exclusions,
)
from vision.detect import DetectorConfig, TagDetector
from vision.render import (
    Brick,
    Effects,
    PinholeCamera,
    Scene,
    Tag,
    brick_top_corners_world,
    overhead_pose,
    render,
    tag_corners_world,
)

CENTER_TOL_PX = 0.8  # vs the expected blob: half a px of mask quantisation at a grid-aligned edge
ANGLE_TOL_DEG = 1.5
EFFECTS = Effects(noise_sigma=2.0, blur_sigma_px=0.7)
NEUTRAL_TABLE = (150, 150, 150)
TAGS = [Tag(0, 150, 150, 0), Tag(4, 150, -150, 30), Tag(1, 300, 120, 10),
        Tag(2, 300, -120, -20), Tag(3, 70, 0, 45)]
BRICKS = [Brick("red", 250, -40, 20), Brick("white", 180, 60, 70), Brick("black", 120, -60, -35),
          Brick("red", 60, 150, -80), Brick("white", 330, 0, 91)]  # 91: image angle near 0/180


def camera(tilt: float = 0.0, height: float = 500.0) -> PinholeCamera:
    r, t = overhead_pose((200, 0, 0), height, tilt_deg=tilt, tilt_axis_deg=30)
    return PinholeCamera(600, 600, 319.5, 239.5, 640, 480).with_pose(r, t)


@cache
def _detector() -> TagDetector:
    return TagDetector(DetectorConfig(quad_decimate=1.0))


@cache
def rendered(name: str):
    """(scene, camera, image, truth, tag detections) of a named scene, rendered once."""
    if name.startswith("main"):  # main-<tilt>-<table>
        _, tilt, table = name.split("-")
        scene = Scene(tags=TAGS, bricks=BRICKS,
                      table_bgr=NEUTRAL_TABLE if table == "neutral" else Scene().table_bgr)
        cam = camera(float(tilt))
    elif name == "far":  # 700 mm up; tag 191 has 84 % black cells
        scene = Scene(tags=[Tag(191, 200, 80, 0), Tag(0, 120, -60, 20)],
                      bricks=[Brick("red", 150, 0, 20), Brick("white", 260, 0, 70),
                              Brick("black", 250, -90, -35)])
        cam = camera(0.0, 700.0)
    elif name == "contact":
        tag = Tag(1, 280, 90, 0)
        outer = tag.size_mm * 10 / 8 / 2
        scene = Scene(tags=[tag], bricks=[
            Brick("red", 150, 40, 0), Brick("white", 150, 40 - 15, 0),  # touching, long sides
            Brick("black", 230, -100, 0), Brick("black", 230, -115, 0),  # same colour, touching
            Brick("red", 200, 262, 0),  # a quarter out of the image (u < 0)
            Brick("white", 280, 90 - outer - 7.5, 0),  # against the tag's white border
        ])
        cam = camera(0.0)
    else:
        raise KeyError(name)
    img, truth, _ = render(scene, cam, EFFECTS)
    return scene, cam, img, truth, _detector().detect(img)


MAIN = ["main-0-warm", "main-15-warm", "main-0-neutral", "main-15-neutral"]


# ---------------------------------------------------------------------------------------------
# The honest expectation: which faces of a brick show up in its colour's mask
# ---------------------------------------------------------------------------------------------
def _faces(b: Brick, table_z: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """(outward normal, 4 world corners) of the box's faces."""
    top = brick_top_corners_world(b, table_z)
    bot = top.copy()
    bot[:, 2] = table_z
    faces = [(np.array([0, 0, 1.0]), top), (np.array([0, 0, -1.0]), bot)]
    for i in range(4):
        j = (i + 1) % 4
        quad = np.array([top[i], top[j], bot[j], bot[i]])
        mid = quad.mean(axis=0)
        n = mid - np.array([b.x_mm, b.y_mm, mid[2]])
        faces.append((n / np.linalg.norm(n), quad))
    return faces


def _passes(bgr: np.ndarray, color: BrickColor, table_v: float) -> bool:
    hsv = cv2.cvtColor(np.clip(np.rint(bgr), 0, 255).astype(np.uint8).reshape(1, 1, 3),
                       cv2.COLOR_BGR2HSV)[0, 0]
    ranges = color.hsv_ranges
    if color.v_above_table is not None:  # the floor the detector uses on this image
        v = min(255, round(table_v + color.v_above_table))
        ranges = [((lo[0], lo[1], v), hi) for lo, hi in ranges]
    return any(np.all(hsv >= lo) and np.all(hsv <= hi) for lo, hi in ranges)


def expected_blob(scene: Scene, cam: PinholeCamera, b: Brick, cfg: BrickConfig, img: np.ndarray
                  ) -> tuple[np.ndarray, float]:
    """Centre (px) and long-side angle (deg, [0, 180)) of the minimum-area rectangle of the
    visible faces of ``b`` whose shaded colour (the renderer's Lambert model) passes the HSV
    thresholds of ``b.color`` (as the detector sets them on ``img``)."""
    table_v = table_brightness(cv2.cvtColor(img, cv2.COLOR_BGR2HSV))
    color = next(c for c in cfg.colors if c.name == b.color)
    light = np.asarray(scene.light_dir, float)
    light /= np.linalg.norm(light)
    pts = []
    for n, quad in _faces(b, scene.table_z_mm):
        if n @ (cam.t_wc - quad.mean(axis=0)) <= 0:
            continue  # faces away from the camera
        shade = 0.55 + 0.45 * max(0.0, float(n @ light))
        if _passes(np.asarray(b.color_bgr(), float) * shade, color, table_v):
            pts.append(cam.project(quad))
    rect = cv2.minAreaRect(np.vstack(pts).astype(np.float32))
    (w, h) = rect[1]
    box = cv2.boxPoints(rect)
    e = box[1] - box[0] if math.hypot(*(box[1] - box[0])) >= math.hypot(*(box[3] - box[0])) \
        else box[3] - box[0]
    return np.asarray(rect[0], float), math.degrees(math.atan2(e[1], e[0])) % 180.0


def truth_angle(tb: dict) -> float:
    c = np.asarray(tb["top_corners"])
    e = c[1] - c[0]  # the brick's length runs along its yaw: corner 0 -> 1
    return math.degrees(math.atan2(e[1], e[0])) % 180.0


def angle_diff(a: float, b: float) -> float:
    d = abs(a - b) % 180.0
    return min(d, 180.0 - d)


def match(dets: list[BrickDetection], truth_bricks: list[dict]) -> list[BrickDetection]:
    """For each truth brick, the nearest detection of its colour (asserts one exists)."""
    out = []
    for tb in truth_bricks:
        same = [d for d in dets if d.color == tb["color"]]
        assert same, f"no {tb['color']} detection"
        out.append(min(same, key=lambda d: math.dist(d.center, tb["center"])))
    return out


# ---------------------------------------------------------------------------------------------
# Accuracy on the main scenes
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", MAIN)
def test_every_brick_found_with_colour_centre_and_angle(name):
    scene, cam, img, truth, tags = rendered(name)
    assert {t.id for t in tags} == {0, 1, 2, 3, 4}
    cfg = default_config()
    dets = detect_bricks(img, cfg, exclude_polygons=tag_exclusions(tags))
    assert sorted(d.color for d in dets) == sorted(b.color for b in scene.bricks)
    for b, tb, d in zip(scene.bricks, truth["bricks"], match(dets, truth["bricks"])):
        blob_c, blob_a = expected_blob(scene, cam, b, cfg, img)
        parallax = math.dist(blob_c, tb["center"])
        err_blob = math.dist(d.center, blob_c)
        err_top = math.dist(d.center, tb["center"])
        assert err_blob < CENTER_TOL_PX, (b.color, err_blob)
        assert err_top < parallax + CENTER_TOL_PX, (b.color, err_top, parallax)
        if b.color == "white":  # only the top face passes "bright and unsaturated"
            assert parallax < 0.2 and err_top < CENTER_TOL_PX
        assert angle_diff(d.angle_deg, truth_angle(tb)) < ANGLE_TOL_DEG
        assert angle_diff(d.angle_deg, blob_a) < ANGLE_TOL_DEG
        assert 0.0 <= d.angle_deg < 180.0
        assert d.size_px[0] >= d.size_px[1] > 0
        assert d.score > 0.85 and not d.truncated


def test_parallax_is_what_the_tolerance_is_about():
    """Under tilt the silhouette of a red or black brick is off its top-face centre by several
    pixels; the white brick's blob is its top face."""
    scene, cam, img, truth, _ = rendered("main-15-warm")
    cfg = default_config()
    par = {b.color: 0.0 for b in scene.bricks}
    for b, tb in zip(scene.bricks, truth["bricks"]):
        par[b.color] = max(par[b.color], math.dist(expected_blob(scene, cam, b, cfg, img)[0],
                                                   tb["center"]))
    assert par["black"] > 2.0 and par["red"] > 1.0 and par["white"] < 0.2
    assert max(par.values()) < 5.0


def test_box_order_and_angle_convention():
    _, _, img, _, tags = rendered("main-0-warm")
    for d in detect_bricks(img, exclude_polygons=tag_exclusions(tags)):
        box = np.asarray(d.box)
        assert box.shape == (4, 2)
        long_v, short_v = box[1] - box[0], box[3] - box[0]
        assert np.hypot(*long_v) == pytest.approx(d.size_px[0])
        assert np.hypot(*short_v) == pytest.approx(d.size_px[1])
        assert math.degrees(math.atan2(long_v[1], long_v[0])) == pytest.approx(d.angle_deg)
        # the short side is the long side turned +90 deg in image coordinates (clockwise)
        assert long_v[0] * short_v[1] - long_v[1] * short_v[0] > 0
        assert box.mean(axis=0) == pytest.approx(d.center)
        assert d.area_px == pytest.approx(d.score * d.size_px[0] * d.size_px[1], rel=1e-6)


# ---------------------------------------------------------------------------------------------
# Tags: exclusion polygons
# ---------------------------------------------------------------------------------------------
def test_tag_exclusion_polygon_is_the_white_border_under_perspective():
    scene, cam, _, truth, _ = rendered("main-15-warm")
    for tag, tt in zip(scene.tags, truth["tags"]):
        outer = cam.project(tag_corners_world(replace(tag, size_mm=tag.size_mm * 10 / 8)))
        got = tag_exclusion_polygon(np.asarray(tt["corners"]))
        assert np.abs(got - outer).max() < 1e-3
    sq = np.array([[0, 8], [8, 8], [8, 0], [0, 0]], float)
    assert tag_exclusion_polygon(sq, border_cells=0) == pytest.approx(sq)
    with pytest.raises(ValueError, match="4 finite"):
        tag_exclusion_polygon(sq[:3])
    with pytest.raises(ValueError, match="degenerate"):
        tag_exclusion_polygon(np.zeros((4, 2)))


def test_without_exclusion_a_mostly_black_tag_is_a_black_brick():
    """Far away (700 mm) the closing fills tag 191's few white cells and its black square
    passes the rectangularity test; the exclusion polygons remove it."""
    scene, _, img, truth, tags = rendered("far")
    t191 = next(t for t in truth["tags"] if t["id"] == 191)
    bare = detect_bricks(img)
    false = [d for d in bare if math.dist(d.center, t191["center"]) < 3.0]
    assert [d.color for d in false] == ["black"]
    assert len(bare) == len(scene.bricks) + 1
    clean = detect_bricks(img, exclude_polygons=tag_exclusions(tags))
    assert sorted(d.color for d in clean) == sorted(b.color for b in scene.bricks)
    # a tag is square: for 2:1 bricks an aspect bound also removes it
    by_aspect = detect_bricks(img, replace(default_config(), min_aspect=1.5))
    assert len(by_aspect) == len(scene.bricks)


def test_without_exclusion_looser_shape_tests_find_tags_as_bricks():
    """The white border (a ring) and the black square are rejected only by their shape; with a
    looser rectangularity every tag gives a white and a black 'brick'."""
    _, _, img, truth, tags = rendered("main-0-warm")
    loose = replace(default_config(), min_rectangularity=0.25)
    bare = detect_bricks(img, loose)
    for tt in truth["tags"]:
        near = {d.color for d in bare if math.dist(d.center, tt["center"]) < 3.0}
        assert near == {"white", "black"}, (tt["id"], near)
    clean = detect_bricks(img, loose, exclude_polygons=tag_exclusions(tags))
    assert len(clean) == len(BRICKS)


# ---------------------------------------------------------------------------------------------
# Contact, image edge
# ---------------------------------------------------------------------------------------------
def test_touching_bricks_and_the_image_edge():
    """Different colours touching: both found, each accurate. Same colour touching: one merged
    blob (twice the area, near-square) that an area or aspect bound rejects. Half out of the
    image, or against a tag's exclusion polygon: ``truncated``, dropped by default."""
    scene, cam, img, truth, tags = rendered("contact")
    excl = tag_exclusions(tags)
    assert [t.id for t in tags] == [1]
    cfg = default_config()
    dets = detect_bricks(img, cfg, exclude_polygons=excl)
    assert sorted(d.color for d in dets) == ["black", "red", "white"]
    for i in (0, 1):
        d = match(dets, [truth["bricks"][i]])[0]
        blob_c, _ = expected_blob(scene, cam, scene.bricks[i], cfg, img)
        assert math.dist(d.center, blob_c) < CENTER_TOL_PX + 0.3  # mixed pixels at the contact
    merged = next(d for d in dets if d.color == "black")
    single = next(d for d in dets if d.color == "red")
    assert merged.area_px == pytest.approx(2 * single.area_px, rel=0.15)
    assert merged.size_px[0] / merged.size_px[1] < 1.2
    pair = Brick("black", 230, -107.5, 0, width_mm=30)  # the two as one 30 x 30 box
    assert math.dist(merged.center, expected_blob(scene, cam, pair, cfg, img)[0]) < CENTER_TOL_PX
    for bound in (replace(cfg, max_area_px=1.5 * single.area_px), replace(cfg, min_aspect=1.5)):
        assert "black" not in {d.color for d in detect_bricks(img, bound, excl)}

    kept = detect_bricks(img, replace(cfg, drop_truncated=False), excl)
    cut = [d for d in kept if d.truncated]
    assert sorted(d.color for d in cut) == ["red", "white"]
    edge = next(d for d in cut if d.color == "red")
    assert edge.box[:, 0].min() < 1.0  # reaches the left image border
    assert len(kept) - len(cut) == len(dets)


@pytest.mark.parametrize("gain", [0.7, 1.3])
def test_white_follows_the_table_when_the_light_changes(gain):
    """Lit at 70 % or 130 %: the default white's floor moves with the table's median V, so every
    brick is still found, the white ones on their top face. A fixed floor (V >= 190) loses the
    white bricks both ways: too dim for it, or a table so bright it is one huge blob."""
    scene, cam, _, _, _ = rendered("main-0-warm")
    img, truth, _ = render(scene, cam, Effects(gain=gain, noise_sigma=2.0), supersample=1)
    tags = _detector().detect(img)
    excl = tag_exclusions(tags)
    cfg = default_config()
    dets = detect_bricks(img, cfg, excl)
    assert sorted(d.color for d in dets) == sorted(b.color for b in scene.bricks)
    for tb, d in zip(truth["bricks"], match(dets, truth["bricks"])):
        if tb["color"] == "white":
            assert math.dist(d.center, tb["center"]) < CENTER_TOL_PX
            assert d.score > 0.85
    fixed = replace(cfg, colors=tuple(replace(c, v_above_table=None) for c in cfg.colors))
    colors = [d.color for d in detect_bricks(img, fixed, excl)]
    assert "white" not in colors and colors.count("red") == 2


def test_table_brightness_is_the_median_v():
    hsv = np.zeros((40, 40, 3), np.uint8)
    hsv[..., 2] = 150
    hsv[:8, :8, 2] = 250  # a small bright brick does not move it
    assert table_brightness(hsv) == 150.0


# ---------------------------------------------------------------------------------------------
# Input validation and configuration
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("image", "message"), [
    (None, "None"),
    ([[1, 2, 3]], "numpy array"),
    (np.zeros((4, 4, 3), np.float32), "uint8"),
    (np.zeros((0, 4, 3), np.uint8), "empty"),
    (np.zeros((4, 4), np.uint8), "BGR"),
    (np.zeros((4, 4, 4), np.uint8), "BGR"),
])
def test_bad_images_are_rejected(image, message):
    with pytest.raises(ValueError, match=message):
        detect_bricks(image)


def test_blank_image_and_bad_polygons():
    assert detect_bricks(np.full((48, 64, 3), 128, np.uint8)) == []
    with pytest.raises(ValueError, match="polygon"):
        detect_bricks(np.zeros((8, 8, 3), np.uint8), exclude_polygons=[[(0, 0), (1, 1)]])


def test_config_round_trips_through_yaml():
    cfg = replace(default_config(), exclude=(((0.0, 0.0), (50.0, 0.0), (50.0, 40.0)),),
                  max_aspect=3.0)
    for c in (default_config(), cfg):
        doc = yaml.safe_load(yaml.safe_dump(config_to_dict(c)))
        assert doc["version"] == 1
        assert config_from_dict(doc) == c
    red, white = config_to_dict(default_config())["colors"][:2]
    assert red["name"] == "red" and len(red["hsv_ranges"]) == 2  # both sides of hue 0/180
    assert "v_above_table" not in red and white["v_above_table"] == 40


def test_config_from_fixed_polygons_excludes_pixels():
    _, _, img, truth, _ = rendered("main-0-warm")
    red = next(t for t in truth["bricks"] if t["color"] == "red")
    u, v = red["center"]
    box = ((u - 40, v - 40), (u + 40, v - 40), (u + 40, v + 40), (u - 40, v + 40))
    cfg = replace(default_config(), exclude=(box,))
    dets = detect_bricks(img, cfg)
    assert all(math.dist(d.center, red["center"]) > 20 for d in dets)


@pytest.mark.parametrize(("doc", "message"), [
    ({"colors": []}, "non-empty"),
    ({}, "missing 'colors'"),
    ({"colors": [{"name": "red", "hsv_ranges": [[[0, 0, 0], [10, 255, 255]]]}], "foo": 1},
     "unknown key"),
    ({"version": 2, "colors": []}, "version"),
    ({"colors": [{"name": "red", "hsv_ranges": [[[170, 0, 0], [10, 255, 255]]]}]}, "wrap"),
    ({"colors": [{"name": "red", "hsv_ranges": [[[0, 0, 0], [190, 255, 255]]]}]}, "0..180"),
    ({"colors": [{"name": "a", "hsv_ranges": [[[0, 0, 0], [9, 9, 9]]]},
                 {"name": "a", "hsv_ranges": [[[0, 0, 0], [9, 9, 9]]]}]}, "unique"),
    ({"colors": [{"name": "a", "hsv_ranges": [[[0, 0, 0], [9, 9, 9]]]}],
      "min_area_px": 500, "max_area_px": 100}, "min_area_px"),
    ({"colors": [{"name": "a", "hsv_ranges": [[[0, 0, 0], [9, 9, 9]]]}],
      "drop_truncated": "yes"}, "true/false"),
    ({"colors": [{"name": "a", "hsv_ranges": [[[0, 0, 0], [9, 9, 9]]]}],
      "open_kernel_px": 2.5}, "integer"),
    ({"colors": [{"name": "a", "hsv_ranges": [[[0, 0, 0], [9, 9, 9]]],
                  "v_above_table": -5}]}, "v_above_table"),
    ({"colors": [{"name": "a", "hsv_ranges": [[[0, 0, 0], [9, 9, 9]]],
                  "v_above_table": "bright"}]}, "v_above_table"),
    ({"colors": [{"name": "a", "hsv_ranges": [[[0, 0, 0], [9, 9, 9]]], "rgb": 1}]},
     "nothing else"),
])
def test_bad_configs_are_rejected(doc, message):
    with pytest.raises(ValueError, match=message):
        config_from_dict(doc)
