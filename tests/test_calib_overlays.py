"""``--overlay FILE.png`` on ``calibrate camera``, ``calibrate table`` and ``calibrate arm``:
pictures of what the calibration used (where the corners/tags were found) and how large the
residuals are (arrows, scaled), and the drawing helpers behind them (``vision.overlay``)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.helpers import invoke
from vision.overlay import ORANGE, RED, draw_cells, draw_residuals, residual_scale

FIX = Path(__file__).resolve().parents[1] / "fixtures" / "recorded"
TABLE_IMAGE = FIX / "table" / "000000.jpg"


def near(img, xy, color, r=3, tol=60):
    """Whether a pixel within ``r`` of ``xy`` has about ``color`` (BGR)."""
    x, y = int(round(xy[0])), int(round(xy[1]))
    patch = img[max(0, y - r):y + r + 1, max(0, x - r):x + r + 1].reshape(-1, 3).astype(int)
    return bool((np.abs(patch - np.asarray(color)).max(axis=1) < tol).any())


def test_residual_scale_is_1_2_5_and_arrows_point_to_the_prediction():
    found = np.array([[50.0, 50.0], [150.0, 100.0]])
    pred = found + [[0.4, 0.0], [0.0, -0.2]]
    assert residual_scale(found, pred, 40.0) == 100.0
    assert residual_scale(found, found + 30.0, 40.0) == 1.0
    img = draw_residuals(np.zeros((200, 200, 3), np.uint8), found, pred, legend="test")
    assert near(img, (50 + 40 - 4, 50), ORANGE)  # the tip, 0.4 px x 100 to the right
    assert near(img, (150, 100 - 20 + 2), ORANGE)  # 0.2 px x 100 upwards
    assert not near(img, (50 - 30, 50), ORANGE)  # nothing on the other side
    assert img[190:, :200].any()  # the legend at the bottom


def test_draw_cells_tints_the_missing_cells():
    img = draw_cells(np.full((100, 100, 3), 200, np.uint8), (4, 4), [(0, 0)])
    assert img[10, 10, 2] > img[10, 10, 0] + 30  # red-tinted
    assert abs(int(img[60, 60, 2]) - int(img[60, 60, 0])) < 5  # untouched


def test_calibrate_camera_overlay_even_when_refused(tmp_path):
    from tests.test_coverage import CENTRAL
    from tests.test_intrinsics import BOARD, CAM, SQUARE, render

    rng = np.random.default_rng(5)
    paths = []
    for i, p in enumerate(CENTRAL):
        paths.append(tmp_path / f"c{i}.png")
        cv2.imwrite(str(paths[-1]), render(CAM, p, rng=rng)[0])
    pic = tmp_path / "cal.png"
    res = invoke("calibrate", "camera", *paths, "--board", f"{BOARD[0]}x{BOARD[1]}",
                 "--square", SQUARE, "-o", tmp_path / "c.yaml", "--overlay", pic)
    assert res.exit_code == 1 and not (tmp_path / "c.yaml").exists()  # refused...
    assert f"overlay written to {pic}" in res.stderr  # ...but the picture shows why
    img = cv2.imread(str(pic))
    assert img.shape == (480, 640, 3)
    assert img[470, 630, 2] > img[470, 630, 0] + 30  # a missing corner cell, tinted red
    from calib.intrinsics import find_corners

    corners = find_corners(cv2.imread(str(paths[0]), 0), BOARD)
    assert near(img, corners[20], (0, 200, 0), r=2)  # the found corners, green dots


def test_calibrate_table_overlay_shows_tags_and_layout_residuals(tmp_path):
    from vision.detect import DetectorConfig, TagDetector

    pic = tmp_path / "table.png"
    res = invoke("calibrate", "table", TABLE_IMAGE, "--layout", "seed", "-o",
                 tmp_path / "t.yaml", "--overlay", pic)
    assert res.exit_code == 0, res.output
    img = cv2.imread(str(pic))
    src = cv2.imread(str(TABLE_IMAGE))
    assert img.shape == src.shape
    dets = TagDetector(DetectorConfig(quad_decimate=1.0)).detect(cv2.imread(str(TABLE_IMAGE), 0))
    layout_ids = {0, 1, 2, 3, 4}
    for d in dets:
        assert near(img, d.corners[0], RED, r=2)  # corner 0 marked, as draw_tags does
        if d.id in layout_ids:
            assert near(img, d.center, (0, 200, 0), r=2)


def test_bad_overlay_path_is_refused_before_anything_runs(tmp_path):
    res = invoke("calibrate", "table", TABLE_IMAGE, "--layout", "seed", "-o",
                 tmp_path / "t.yaml", "--overlay", tmp_path / "t.gif")
    assert res.exit_code == 2 and "must end in .png or .jpg" in res.output
    res = invoke("calibrate", "table", TABLE_IMAGE, "--layout", "seed", "-o",
                 tmp_path / "t.yaml", "--overlay", tmp_path / "none" / "t.png")
    assert res.exit_code == 2 and "does not exist" in res.output
    assert list(tmp_path.iterdir()) == []


def test_arm_overlay_marks_outlier_poses_red():
    from calib.armcal import PoseSample, calibrate_with_arm, effector_tag_corners
    from cli.calibrate import arm_overlay
    from tests.test_armcal import OFFSET, model_of, synthetic
    from vision.tags import tag_corners

    poses, cam, rng = synthetic(seed=2)
    uv = cam.project(effector_tag_corners(poses, OFFSET, 30.0).reshape(-1, 3)).reshape(-1, 4, 2)
    uv += rng.normal(0, 0.1, uv.shape)
    uv[5] += 15.0  # one outlier pose
    table = {0: tag_corners(200, -80, 10.0, 30.0, -60.0),
             1: tag_corners(260, 70, -20.0, 30.0, -60.0)}
    samples = []
    for i, (p, c) in enumerate(zip(poses, uv, strict=False)):
        tags = {9: c, **{tid: cam.project(w) for tid, w in table.items()}}
        samples.append(PoseSample(f"P{i + 1:02d}", tuple(p), tags))
    res = calibrate_with_arm(samples, model_of(cam), (640, 480), tag_id=9, tag_dz_mm=4.0,
                             table_z_touch_mm=-60.0)
    assert res.outliers == ["P06"]
    img = arm_overlay((640, 480), samples, res)
    assert img.shape == (480, 640, 3)
    assert near(img, uv[5][0], RED, r=4)  # the outlier's arrows, red
    assert near(img, uv[0][0], ORANGE, r=4) or near(img, uv[0][0], (0, 200, 0), r=2)
    for w in table.values():  # the table tags, corner 0 marked as draw_tags does
        assert near(img, cam.project(w)[0], RED, r=2)


@pytest.mark.slow
def test_calibrate_arm_cli_writes_the_overlay(tmp_path):
    from hal.simworld import forget_worlds
    from tests.test_armcal import QUICK_ARGS, SCENE, write_intrinsics

    forget_worlds()
    try:
        k = write_intrinsics(tmp_path / "camera.yaml", SCENE)
        pic = tmp_path / "arm.png"
        uri = f"sim://{SCENE}"
        res = invoke("calibrate", "arm", "--hal", uri, "--camera", uri, "--intrinsics", k,
                     "-o", tmp_path / "table.yaml", "--tag-dz", 4, "--table-z", -59.8,
                     *QUICK_ARGS, "--overlay", pic)
        assert res.exit_code == 0, res.output
        img = cv2.imread(str(pic))
        assert img.shape == (480, 640, 3) and (img != 90).any()
    finally:
        forget_worlds()
