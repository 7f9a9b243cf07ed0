"""Table calibration (seed and projective methods), the table file, and locating objects."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
import yaml

from calib.files import CalibrationFileError, CameraModel
from calib.locate import locate_bricks, locate_tags
from calib.table import (
    BUILTIN_LAYOUTS,
    CalibrationError,
    load_layout,
    load_table,
    save_table,
)
from vision.detect import DetectorConfig, TagDetector
from vision.render import Effects, PinholeCamera, Scene, Tag, overhead_pose, render

DIST = (-0.25, 0.08, 0.001, -0.001, 0.0)
LAYOUT = load_layout("seed")  # the shipped example layout (seed 001's table)
TEST_TAGS = [Tag(20 + i, x, y, yaw, 30.0) for i, (x, y, yaw) in enumerate(
    [(200, 60, 10), (220, -60, -15), (240, 0, 170), (180, -10, 95), (200, 110, -100)])]
DETECTOR = TagDetector(DetectorConfig(quad_decimate=1.0))


def scene_image(tilt=0.0, dist=(0, 0, 0, 0, 0), extra=(), noise=1.0):
    r, t = overhead_pose((230, 0, LAYOUT.table_z_mm), 600, tilt_deg=tilt, tilt_axis_deg=180)
    cam = PinholeCamera(600, 600, 319.5, 239.5, 640, 480, dist=dist).with_pose(r, t)
    tags = [Tag(i, g.x_mm, g.y_mm, g.yaw_deg, g.size_mm) for i, g in LAYOUT.tags.items()]
    scene = Scene(tags=tags + TEST_TAGS + list(extra), table_z_mm=LAYOUT.table_z_mm)
    img, truth, _ = render(scene, cam, Effects(noise_sigma=noise))
    return img, truth, cam


@pytest.fixture(scope="module")
def tilted():
    img, truth, cam = scene_image(20.0, DIST)
    return DETECTOR.detect(img), truth, CameraModel(cam.K, np.asarray(DIST), 640, 480)


@pytest.fixture(scope="module")
def straight():
    img, truth, _ = scene_image(0.0)
    return DETECTOR.detect(img), truth


def errors(cal, dets, truth, ids=range(20, 25)):
    world = {g["id"]: g for g in truth["tags"]}
    located = {o.id: o for o in locate_tags(cal, [d for d in dets if d.id in ids])}
    assert set(located) == set(ids)
    pos = [math.hypot(o.x_mm - world[i]["world"][0], o.y_mm - world[i]["world"][1])
           for i, o in located.items()]
    yaw = [abs((o.yaw_deg - world[i]["yaw_deg"] + 180) % 360 - 180) for i, o in located.items()]
    return max(pos), max(yaw)


def test_projective_with_intrinsics_is_exact_under_tilt_and_distortion(tilted):
    dets, truth, cam = tilted
    cal = calibrate(dets, camera=cam)
    pos, yaw = errors(cal, dets, truth)
    assert pos < 0.5 and yaw < 0.5
    assert cal.max_residual_mm < 0.5 and len(cal.residuals) == 5


def test_projective_without_intrinsics_is_biased_by_distortion(tilted):
    dets, truth, _ = tilted
    pos, _ = errors(calibrate(dets), dets, truth)
    assert 0.5 < pos < 3.0  # the homography cannot undo the lens


def test_seed_method_is_good_only_straight_down(straight, tilted):
    dets, truth = straight
    cal = calibrate(dets, method="seed", max_residual_mm=10)
    pos, yaw = errors(cal, dets, truth)
    assert pos < 6.0 and yaw < 2.0
    with pytest.raises(CalibrationError, match="residual .* exceeds 2.00 mm"):
        calibrate(tilted[0], method="seed")  # the residual check catches the tilted camera


def calibrate(dets, method="projective", camera=None, max_residual_mm=2.0, layout=LAYOUT):
    from calib.table import calibrate_table

    return calibrate_table(dets, layout, (640, 480), method=method, camera=camera,
                           max_residual_mm=max_residual_mm)


@dataclass
class Det:
    id: int
    center: tuple
    corners: tuple


def square(u, v, side):
    h = side / 2
    # AprilTag order as seen straight down with +x up in the image: bl, br, tr, tl
    return ((u + h, v + h), (u + h, v - h), (u - h, v - h), (u - h, v + h))


def test_seed_formulas_by_hand():
    """Origin tag 30 px wide -> r = 1 mm/px; image up = +x, image left = +y (seed camera)."""
    o = Det(0, (300.0, 300.0), square(300, 300, 30))
    # the reference tag (150, -150) seen 5 % too far from the arm origin in x, 10 % in y
    ref = Det(4, (300 + 1.1 * 150 + 150, 300 + 150 - 1.05 * 150), square(0, 0, 30))
    others = [Det(i, (300.0 - 10 * i, 100.0), square(0, 0, 30)) for i in (1, 2, 3)]
    cal = calibrate([o, ref, *others], method="seed", max_residual_mm=1e9)
    assert cal.mm_per_px == pytest.approx(1.0)
    assert cal.dilation == pytest.approx((1.05, 1.1))
    (x, y), = cal.pixel_to_table([ref.center])
    assert (x, y) == pytest.approx((150, -150))
    (x, y), = cal.pixel_to_table([(310.0, 280.0)])  # 10 px right, 20 px up of tag 0
    assert (x, y) == pytest.approx(((150 + 20) / 1.05, (150 - 10) / 1.1))


def test_points_above_the_table_need_the_camera_pose(tilted):
    dets, _, cam = tilted
    with pytest.raises(CalibrationError, match="intrinsics"):
        calibrate(dets).pixel_to_table([(320, 240)], height_mm=20)
    with pytest.raises(CalibrationError, match="table plane only"):
        calibrate(dets, method="seed", max_residual_mm=1e9).pixel_to_table([(1, 1)], 20)


def test_a_tag_on_a_block_maps_right_with_its_height(tilted):
    _, _, cam = tilted
    block = Tag(30, 240, 30, 0, 30.0, z_mm=LAYOUT.table_z_mm + 40)
    img, truth, _ = scene_image(20.0, DIST, extra=[block])
    dets = DETECTOR.detect(img)
    cal = calibrate(dets, camera=cam)
    d = next(d for d in dets if d.id == 30)
    (x, y), = cal.pixel_to_table([d.center], height_mm=40)
    assert math.hypot(x - 240, y - 30) < 0.5
    (x0, y0), = cal.pixel_to_table([d.center])  # taken as lying on the table instead:
    assert math.hypot(x0 - 240, y0 - 30) > 5  # several mm off, which is why heights matter
    # and back: the estimated camera pose projects the block's tag where it was rendered
    uv = cal.table_to_pixel([[240, 30, LAYOUT.table_z_mm + 40]])[0]
    assert np.hypot(*(uv - np.asarray(truth["tags"][-1]["center"]))) < 0.2


def test_missing_layout_tags_are_named(straight):
    dets, _ = straight
    with pytest.raises(CalibrationError, match=r"tag\(s\) 2, 3 not visible"):
        calibrate([d for d in dets if d.id not in (2, 3)])
    with pytest.raises(CalibrationError, match=r"tag\(s\) 4 not visible"):
        calibrate([d for d in dets if d.id != 4], method="seed")


def test_wrong_layout_position_is_refused_naming_the_tag(straight, tmp_path):
    dets, _ = straight
    doc = yaml.safe_load((BUILTIN_LAYOUTS / "seed.yaml").read_text())
    doc["tags"][3]["x_mm"] += 12  # tag 2 measured wrongly
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(doc))
    with pytest.raises(CalibrationError, match="at tag 2"):
        calibrate(dets, layout=load_layout(tmp_path / "bad.yaml"))


@pytest.mark.slow
def test_camera_size_must_match(tilted):
    dets, _, cam = tilted
    small = CameraModel(cam.camera_matrix, cam.distortion, 320, 240)
    with pytest.raises(CalibrationError, match="320x240"):
        calibrate(dets, camera=small)


@pytest.mark.parametrize("method", ["projective", "seed"])
def test_file_round_trip(tilted, straight, tmp_path, method):
    dets = tilted[0] if method == "projective" else straight[0]
    cam = tilted[2] if method == "projective" else None
    cal = calibrate(dets, method=method, camera=cam, max_residual_mm=10)
    save_table(tmp_path / "table.yaml", cal)
    back = load_table(tmp_path / "table.yaml")
    pts = [(100.0, 100.0), (320.0, 240.0), (500.0, 400.0)]
    assert np.allclose(back.pixel_to_table(pts), cal.pixel_to_table(pts), atol=1e-6)
    assert back.method == method and back.image_size == (640, 480)
    assert [r.id for r in back.residuals] == [r.id for r in cal.residuals]
    back.check_image_size((640, 480))
    with pytest.raises(CalibrationError, match="640x480"):
        back.check_image_size((1280, 720))


@pytest.mark.parametrize(("edit", "message"), [
    (lambda d: d.update(armsm_table_version=3), "version 3"),
    (lambda d: d.pop("homography"), "homography"),
    (lambda d: d.update(homography=[[1, 2], [3, 4]]), "shape"),
    (lambda d: d.pop("layout"), "layout"),
    (lambda d: d.update(method="magic"), "unknown method"),
])
def test_bad_table_files(tilted, tmp_path, edit, message):
    save_table(tmp_path / "t.yaml", calibrate(tilted[0], camera=tilted[2]))
    doc = yaml.safe_load((tmp_path / "t.yaml").read_text())
    edit(doc)
    (tmp_path / "t.yaml").write_text(yaml.safe_dump(doc))
    with pytest.raises(CalibrationFileError, match=message):
        load_table(tmp_path / "t.yaml")


@pytest.mark.parametrize(("doc", "message"), [
    ({"tags": []}, "non-empty"),
    ({"tags": [{"id": 1, "x_mm": 0}]}, "y_mm"),
    ({"tags": [{"id": 1, "x_mm": 0, "y_mm": 0}, {"id": 1, "x_mm": 5, "y_mm": 0}]}, "twice"),
    ({"origin": 7, "tags": [{"id": 1, "x_mm": 0, "y_mm": 0}]}, "origin tag 7"),
    ({"tags": [{"id": 1, "x_mm": float("nan"), "y_mm": 0}]}, "x_mm must be a finite number"),
    ({"tag_size_mm": -3, "tags": [{"id": 1, "x_mm": 0, "y_mm": 0}]}, "tag_size_mm"),
])
def test_bad_layouts(tmp_path, doc, message):
    (tmp_path / "l.yaml").write_text(yaml.safe_dump(doc))
    with pytest.raises(CalibrationFileError, match=message):
        load_layout(tmp_path / "l.yaml")


def test_brick_yaw_is_the_long_side_mod_180(straight):
    cal = calibrate(straight[0])

    @dataclass
    class B:
        color: str
        center: tuple
        box: tuple

    # a 40 x 20 px box, long side along the image's u axis = the arm's y axis
    (loc,) = locate_bricks(cal, [B("red", (320.0, 240.0),
                                   ((300, 250), (340, 250), (340, 230), (300, 230)))])
    assert loc.color == "red" and loc.kind == "brick"
    assert loc.yaw_deg == pytest.approx(90.0, abs=0.5)
    assert set(loc.as_dict()) >= {"color", "x_mm", "y_mm", "yaw_deg"}


def test_layout_tag_corners_are_where_the_renderer_puts_the_tag():
    """A layout tag's arm-frame corners (``LayoutTag.corners_mm``) are the rendered tag's
    (``vision.tags``, the geometry both share), in AprilTag order."""
    from calib.table import LayoutTag
    from vision.render import tag_corners_world

    lt = LayoutTag(5, 180.0, -40.0, 25.0, 28.0)
    assert np.array_equal(lt.corners_mm(3.0),
                          tag_corners_world(Tag(5, 180.0, -40.0, 25.0, 28.0), 3.0))
    c = lt.corners_mm()
    assert np.allclose(c.mean(axis=0), [180.0, -40.0, 0.0])
    bl_to_br = c[1] - c[0]
    assert math.degrees(math.atan2(bl_to_br[1], bl_to_br[0])) == pytest.approx(25.0)
