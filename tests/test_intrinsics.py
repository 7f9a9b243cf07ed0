"""Camera intrinsics from rendered chessboards with known intrinsics and lens distortion.

The boards are rendered once per module (``vision.boards``, exact distortion, analytic
anti-aliasing, a 1 px Gaussian lens blur and 1 grey level of noise, fixed seed). Tolerances and
why (measured values in the comments; seeds 2-7 give the same picture):

* fx, fy within 0.5 % (measured about 0.01 %) and cx, cy within 2 px (measured about 0.1 px):
  corner noise after ``cornerSubPix`` is about 0.02-0.03 px RMS.
* Whole model: pixel -> true viewing ray -> recovered model, over the whole image, corners
  included: < 0.5 px (measured 0.1-0.3 px over seeds). It is dominated by the principal point,
  the least constrained parameter (about 0.1 px statistical error with 12 views), which a camera
  rotation of ~0.01° absorbs; after the best such rotation (the part the table calibration takes
  up) the difference, i.e. focal length and distortion, is < 0.3 px (measured under 0.1 px).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from calib.files import load_camera
from calib.intrinsics import calibrate_camera, find_corners
from cli.main import cli
from vision.boards import facing_pose, normalized_coords, render_chessboard
from vision.render import PinholeCamera, look_at

DIST = (-0.25, 0.08, 0.001, -0.0015, 0.0)
CAM = PinholeCamera(600, 600, 319.5, 239.5, 640, 480, dist=DIST)
COLS, ROWS, SQUARE = 10, 7, 25.0  # squares; inner corners 9 x 6
BOARD = (COLS - 1, ROWS - 1)
# centre pixel, distance mm, tilt deg, tilt axis deg, roll deg: tilted 35-50°, covering the image
POSES = [((320, 240), 520, 0, 0, 0), ((320, 240), 450, 45, 0, 5), ((320, 240), 450, 45, 90, -5),
         ((190, 140), 500, 35, 45, 10), ((460, 140), 500, 35, 135, -10),
         ((190, 340), 500, 35, -45, -8), ((460, 340), 500, 35, -135, 8),
         ((320, 120), 470, 40, 10, 3), ((320, 360), 470, 40, 190, -3),
         ((170, 240), 470, 40, 100, 90), ((470, 240), 470, 40, -80, -90),
         ((320, 240), 560, 50, 60, 20)]


def render(camera, pose, cols=COLS, rows=ROWS, rng=None):
    r, t = facing_pose(camera, *pose)
    return render_chessboard(camera, r, t, cols, rows, SQUARE, supersample=1, blur_sigma_px=1.0,
                             noise_sigma=1.0, rng=rng or np.random.default_rng(0))


@pytest.fixture(scope="module")
def views():
    """[(name, image, truth corners)] for the 12 poses, and a view with the board half outside."""
    rng = np.random.default_rng(3)
    out = [(f"board{i:02d}.png", *render(CAM, p, rng=rng)) for i, p in enumerate(POSES)]
    off, _ = render(CAM, ((640, 240), 500, 20, 0, 0), rng=rng)
    return out, ("off_image.png", off)


@pytest.fixture(scope="module")
def result(views):
    boards, off = views
    images = [(n, img) for n, img, _ in boards[:6]] + [off] + [(n, i) for n, i, _ in boards[6:]]
    return calibrate_camera(images, BOARD, SQUARE)


def model_difference(model, rotate: bool = False, step: int = 4) -> float:
    """Max over a pixel grid of |pixel - recovered projection of its true viewing ray| (px);
    ``rotate``: after the camera rotation that minimises it (Gauss-Newton)."""
    u, v = np.meshgrid(np.arange(0, 640, step, float), np.arange(0, 480, step, float))
    px = np.stack([u.ravel(), v.ravel()], axis=1)
    xy = normalized_coords(CAM.K, DIST, px)
    rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)

    def diff(rvec):
        uv, _ = cv2.projectPoints(rays, rvec, np.zeros(3), model.camera_matrix, model.distortion)
        return uv.reshape(-1, 2) - px

    r = np.zeros(3)
    for _ in range(4 if rotate else 0):
        f0 = diff(r).ravel()
        jac = np.stack([(diff(r + dv).ravel() - f0) / 1e-7 for dv in np.eye(3) * 1e-7], axis=1)
        r = r - np.linalg.lstsq(jac, f0, rcond=None)[0]
    return float(np.linalg.norm(diff(r), axis=1).max())


# --- the renderer's ground truth --------------------------------------------------------------
@pytest.mark.parametrize(("camera", "pose", "cols", "rows"), [
    (CAM, ((320, 240), 500, 20, 40, 0), 10, 7),
    (CAM, ((320, 240), 500, 20, 40, 100), 10, 7),
    (CAM, ((320, 240), 500, 20, 40, 200), 10, 7),
    (CAM, ((330, 250), 480, 195, 40, 30), 10, 7),    # seen from behind: OpenCV mirrors the order
    (CAM, ((330, 250), 480, 20, 40, 150), 9, 8),     # 8 x 7 inner corners
    (CAM, ((330, 250), 450, 20, 40, 170), 9, 7),     # 8 x 6: even x even, 180° ambiguity
    (CAM.with_pose(*look_at((100, 50, 600), (0, 0, 0))), ((300, 260), 520, 25, 0, 250), 10, 7),
])
def test_truth_corners_match_opencv(camera, pose, cols, rows):
    """Same order as findChessboardCorners and the pixel-centre convention (a half-pixel slip
    or a reversed order would be >= 0.5 px off)."""
    img, truth = render(camera, pose, cols, rows)
    found = find_corners(img, (cols - 1, rows - 1))
    assert found is not None
    assert truth.shape == ((cols - 1) * (rows - 1), 2)
    assert np.abs(found - truth).max() < 0.15


# --- calibration --------------------------------------------------------------------------------
@pytest.mark.slow
def test_recovers_intrinsics(result):
    m = result.model
    assert m.width == 640 and m.height == 480
    assert m.fx == pytest.approx(600, rel=5e-3) and m.fy == pytest.approx(600, rel=5e-3)
    assert abs(m.cx - 319.5) < 2.0 and abs(m.cy - 239.5) < 2.0
    assert m.distortion.shape == (5,) and m.distortion[4] == 0.0  # k3 fixed, as ROS does
    assert model_difference(m) < 0.5
    assert model_difference(m, rotate=True) < 0.3


@pytest.mark.slow
def test_rms_and_per_image_errors(result, views):
    boards, _ = views
    assert result.rms_px < 0.1 and result.model.rms_px == result.rms_px
    names = [n for n, _, _ in result.per_image]
    assert names[6] == "off_image.png" and len(names) == len(boards) + 1
    for name, found, err in result.per_image:
        assert found == (name != "off_image.png")
        assert (err is None) if not found else (0 < err < 0.1)


@pytest.mark.slow
def test_image_without_board_is_rejected_and_named(result):
    assert result.rejected == ["off_image.png"]


@pytest.mark.slow
def test_too_few_boards_is_refused(views):
    boards, off = views
    images = [boards[0][1], off[1], boards[1][1]]  # unnamed: "image 1", "image 2", ...
    with pytest.raises(ValueError, match=r"found in 2 of 3 images, at least 3 .*image 2"):
        calibrate_camera(images, BOARD, SQUARE)


@pytest.mark.slow
def test_images_of_different_sizes_are_refused(views):
    boards, _ = views
    small = cv2.resize(boards[1][1], (320, 240))
    with pytest.raises(ValueError, match="differ in size: b is 320x240, a is 640x480"):
        calibrate_camera([("a", boards[0][1]), ("b", small)], BOARD, SQUARE)


@pytest.mark.slow
def test_absurd_rms_and_wrong_board_are_refused(views):
    boards, _ = views
    images = [(n, img) for n, img, _ in boards[:5]]
    with pytest.raises(ValueError, match="RMS error .* exceeds"):
        calibrate_camera(images, BOARD, SQUARE, max_rms_px=1e-3)
    with pytest.raises(ValueError, match="8x6 chessboard was found in 0 of 2"):
        calibrate_camera(images[:2], (8, 6), SQUARE)


@pytest.mark.slow
def test_progress_is_reported_per_image(views):
    boards, _ = views
    seen = []
    calibrate_camera([(n, img) for n, img, _ in boards[:4]], BOARD, SQUARE,
                     progress=lambda done, total, name: seen.append((done, total, name)))
    assert seen == [(i + 1, 4, boards[i][0]) for i in range(4)]


# --- armsm calibrate camera ------------------------------------------------------------------
@pytest.fixture(scope="module")
def image_dir(views, tmp_path_factory):
    boards, (off_name, off) = views
    d = tmp_path_factory.mktemp("chessboards")
    for name, img, _ in boards:
        cv2.imwrite(str(d / name), img)
    cv2.imwrite(str(d / off_name), off)
    (d / "broken.png").write_bytes(b"not an image")
    return d


def run(*args):
    return CliRunner().invoke(cli, ["calibrate", "camera", *map(str, args)])


@pytest.mark.slow
def test_cli_writes_a_camera_file(image_dir, tmp_path, result):
    out = tmp_path / "camera.yaml"
    images = sorted(image_dir.glob("board*.png")) + [image_dir / "off_image.png"]
    res = run(*images, "--board", "9x6", "--square", SQUARE, "-o", out, "--name", "webcam")
    assert res.exit_code == 0, res.output
    assert "off_image.png: no board found, rejected" in res.output
    assert "1 rejected: " in res.output and "board03.png: 0.0" in res.output
    cam = load_camera(out)
    assert (cam.width, cam.height, cam.name) == (640, 480, "webcam")
    # the same images (PNG is lossless) give the same calibration as the library call
    np.testing.assert_allclose(cam.camera_matrix, result.model.camera_matrix, rtol=1e-6)
    np.testing.assert_allclose(cam.distortion, result.model.distortion, atol=1e-8)
    assert cam.rms_px == pytest.approx(result.rms_px)


@pytest.mark.slow
def test_cli_failure_writes_nothing_and_keeps_an_existing_file(image_dir, tmp_path):
    out = tmp_path / "camera.yaml"
    res = run(image_dir / "off_image.png", "--board", "9x6", "--square", "25", "-o", out)
    assert res.exit_code != 0
    assert "armsm: error: the 9x6 chessboard was found in 0 of 1 images" in res.output
    assert not out.exists() and list(tmp_path.iterdir()) == []
    out.write_text("old calibration\n")
    res = run(*sorted(image_dir.glob("board*.png"))[:2], "--board", "9x6", "--square", "25",
              "-o", out)
    assert res.exit_code != 0 and "at least 3 needed" in res.output
    assert out.read_text() == "old calibration\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["camera.yaml"]  # no temp file left


@pytest.mark.parametrize(("args", "message"), [
    (["--board", "9by6"], "armsm: error: --board '9by6' is not like 9x6"),
    (["--board", "1x6"], "armsm: error: --board '1x6' is not like 9x6"),
    (["--board", "9x6", "--square", "-3"], "armsm: usage error: Invalid value for '--square'"),
    (["--board", "2x6"], "armsm: error: --board '2x6' is not like 9x6"),
    (["--board", "9x6", "BROKEN"], "armsm: error: cannot read image"),
    (["--board", "9x6", "MISSING"], "armsm: error: cannot read image"),
])
def test_cli_bad_input_is_one_error_line(image_dir, tmp_path, args, message):
    extra = {"BROKEN": str(image_dir / "broken.png"), "MISSING": str(image_dir / "nope.png")}
    args = [extra.get(a, a) for a in args]
    if "--square" not in args:
        args += ["--square", "25"]
    out = tmp_path / "camera.yaml"
    res = run(image_dir / "board00.png", *args, "-o", out)
    assert res.exit_code != 0 and not out.exists()
    lines = [ln for ln in res.output.splitlines() if ln.startswith("armsm: ")]
    assert len(lines) == 1 and lines[0].startswith(message), res.output
    assert "Traceback" not in res.output
