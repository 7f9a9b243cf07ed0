"""Lens models end to end: every ``distortion_model`` a camera file can name (plumb_bob,
rational_polynomial, equidistant = OpenCV's fisheye) is read, written, projected and undistorted
with its own model; unknown models and wrong coefficient counts are refused naming the field; the
renderer renders through a fisheye lens; the table calibration and ``armsm calibrate camera
--model fisheye`` use it.

Tolerances: undistortion inverts ``cv2.(fisheye.)projectPoints`` to 0.05 px (measured ~1e-9 px);
corners found in a remapped (undistorted) fisheye image land where the pinhole model puts them
to 0.3 px (corner finder ~0.05 px plus bilinear remap); tags located through a fisheye
calibration within 0.5 mm (as the plumb_bob table test).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import yaml

from calib.files import CalibrationFileError, CameraModel, load_camera, save_camera
from hal.camerainfo import DISTORTION_MODELS

K = np.array([[330.0, 0, 319.5], [0, 331.0, 239.5], [0, 0, 1]])
FE = np.array([0.05, -0.02, 0.004, -0.001])  # k1..k4 of a ~110 deg wide-angle lens
COEFFS = {"plumb_bob": np.array([-0.25, 0.08, 0.001, -0.0015, 0.01]),
          "rational_polynomial": np.array([-0.2, 0.05, 0.001, -0.001, 0.0, 0.1, 0.02, 0.0]),
          "equidistant": FE}


def ros_file(path, model, coeffs, k=K):
    doc = {"image_width": 640, "image_height": 480, "camera_name": "wide",
           "camera_matrix": {"rows": 3, "cols": 3, "data": [float(v) for v in k.ravel()]},
           "distortion_model": model,
           "distortion_coefficients": {"rows": 1, "cols": len(coeffs),
                                       "data": [float(v) for v in coeffs]}}
    path.write_text(yaml.safe_dump(doc))
    return path


def rays(max_deg=60.0, n=400, seed=0):
    """Camera-frame points (n x 3, mm) at up to ``max_deg`` from the optical axis."""
    rng = np.random.default_rng(seed)
    th = np.radians(rng.uniform(0, max_deg, n))
    ph = rng.uniform(0, 2 * math.pi, n)
    d = rng.uniform(200, 900, n)
    return np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], 1) * d[:, None]


def opencv_project(model, pts, coeffs, k=K):
    if model == "equidistant":
        uv, _ = cv2.fisheye.projectPoints(pts.reshape(-1, 1, 3), np.zeros((1, 1, 3)),
                                          np.zeros((1, 1, 3)), k, coeffs)
    else:
        uv, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), k, coeffs)
    return uv.reshape(-1, 2)


# --- files and models ---------------------------------------------------------------------------
@pytest.mark.parametrize("model", sorted(DISTORTION_MODELS))
def test_every_model_round_trips_and_inverts_its_projection(tmp_path, model):
    coeffs = COEFFS[model]
    cam = load_camera(ros_file(tmp_path / "in.yaml", model, coeffs))
    assert cam.distortion_model == model and cam.fisheye == (model == "equidistant")
    save_camera(tmp_path / "out.yaml", cam)
    doc = yaml.safe_load((tmp_path / "out.yaml").read_text())
    assert doc["distortion_model"] == model
    back = load_camera(tmp_path / "out.yaml")
    assert back.distortion_model == model and np.allclose(back.distortion, coeffs)
    pts = rays(60.0 if model == "equidistant" else 40.0)
    px = opencv_project(model, pts, coeffs)
    assert np.abs(back.project(pts) - px).max() < 1e-9  # the model's own projection
    ideal = back.undistort_points(px, K)  # back to a distortion-free camera with the same K
    want = (pts[:, :2] / pts[:, 2:]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    assert np.abs(ideal - want).max() < 0.05
    xy = back.undistort_points(px)  # normalised coordinates
    assert np.abs(xy - pts[:, :2] / pts[:, 2:]).max() < 0.05 / K[0, 0]


def test_an_equidistant_file_is_not_read_as_plumb_bob(tmp_path):
    """The issue's case: read as plumb_bob, a fisheye file is px wrong 150 px from the centre
    (10.7 px with these coefficients); read as equidistant, it is exact."""
    cam = load_camera(ros_file(tmp_path / "fe.yaml", "equidistant", FE))
    p = np.array([[319.5 + 150.0, 239.5]])
    xy = cv2.fisheye.undistortPoints(p.reshape(1, 1, 2), K, FE).reshape(2)
    want = K[0, 0] * xy[0] + K[0, 2]  # the ideal pixel of that ray
    right = cam.undistort_points(p, K)[0, 0]
    wrong = CameraModel(K, np.r_[FE, 0.0], 640, 480).undistort_points(p, K)[0, 0]
    assert abs(right - want) < 0.05 and abs(wrong - want) > 5.0


@pytest.mark.parametrize(("model", "coeffs", "message"), [
    ("fov", [0.9], "distortion_model 'fov' is not supported"),
    ("kannala_brandt", [0.1, 0, 0, 0], "distortion_model 'kannala_brandt' is not supported"),
    (None, [0.1, 0, 0, 0, 0], "distortion_model None is not supported"),
    ("equidistant", [0.1, 0, 0, 0, 0], "equidistant takes 4 distortion_coefficients, the file "
                                       "has 5"),
    ("plumb_bob", [0.1] * 8, "plumb_bob takes 4 or 5 distortion_coefficients, the file has 8"),
    ("rational_polynomial", [0.1] * 5, "rational_polynomial takes 8 or 12 or 14"),
])
def test_unknown_models_and_counts_are_one_line_naming_the_field(tmp_path, model, coeffs,
                                                                 message):
    path = ros_file(tmp_path / "c.yaml", model, coeffs)
    with pytest.raises(CalibrationFileError, match=message) as err:
        load_camera(path)
    assert "\n" not in str(err.value) and str(path) in str(err.value)


def test_a_file_without_the_field_is_plumb_bob(tmp_path):
    path = ros_file(tmp_path / "c.yaml", "plumb_bob", COEFFS["plumb_bob"])
    doc = yaml.safe_load(path.read_text())
    del doc["distortion_model"]
    path.write_text(yaml.safe_dump(doc))
    assert load_camera(path).distortion_model == "plumb_bob"


def test_fisheye_rectified_matrix_is_fisheye_s(tmp_path):
    cam = CameraModel(K, FE, 640, 480, distortion_model="equidistant")
    save_camera(tmp_path / "c.yaml", cam)
    p = np.array(yaml.safe_load((tmp_path / "c.yaml").read_text())["projection_matrix"]["data"])
    want = cv2.fisheye.estimateNewCameraMatrixForUndistortRectify(K, FE, (640, 480), np.eye(3),
                                                                  balance=0.0)
    assert np.allclose(p.reshape(3, 4)[:, :3], want)


# --- the renderer and undistorted images --------------------------------------------------------
def fisheye_camera():
    from vision.render import PinholeCamera

    return PinholeCamera(330, 331, 319.5, 239.5, 640, 480, dist=tuple(FE),
                         distortion_model="equidistant")


def test_renderer_projects_and_casts_rays_through_the_fisheye_model():
    from vision.render import camera_rays

    cam = fisheye_camera()
    pts_c = rays(55.0)
    uv = cam.project(pts_c @ cam.R_wc.T + cam.t_wc)
    assert np.abs(uv - opencv_project("equidistant", pts_c, FE, cam.K)).max() < 1e-9
    r = camera_rays(cam)  # every pixel's ray, projected back, is that pixel
    sample = r[::37, ::41].reshape(-1, 3)
    back = opencv_project("equidistant", sample * 100.0, FE, cam.K)
    vv, uu = np.meshgrid(np.arange(0, 480, 37), np.arange(0, 640, 41), indexing="ij")
    assert np.abs(back - np.stack([uu.ravel(), vv.ravel()], 1)).max() < 1e-6
    with pytest.raises(ValueError, match="4 coefficients"):
        type(cam)(330, 331, 319.5, 239.5, 640, 480, dist=(0.1,) * 5,
                  distortion_model="equidistant")


def test_undistort_maps_rectify_a_rendered_fisheye_board():
    from calib.intrinsics import find_corners
    from vision.boards import facing_pose, normalized_coords, render_chessboard

    cam = fisheye_camera()
    r, t = facing_pose(cam, (250, 200), 260, 30, 20, 5)
    img, truth = render_chessboard(cam, r, t, 10, 7, 25.0, supersample=1, blur_sigma_px=1.0)
    model = CameraModel(cam.K, FE, 640, 480, distortion_model="equidistant")
    flat = cv2.remap(img, *model.undistort_maps(), cv2.INTER_LINEAR)
    xy = normalized_coords(cam.K, FE, truth, fisheye=True)
    want = xy * [cam.fx, cam.fy] + [cam.cx, cam.cy]  # where a pinhole camera sees the corners
    found = find_corners(flat, (9, 6))
    assert found is not None and np.abs(found - want).max() < 0.3
    assert np.abs(model.undistort_points(truth, cam.K) - want).max() < 0.05
    bent = find_corners(img, (9, 6))
    assert bent is not None and np.abs(bent - want).max() > 5.0  # the raw image is bent


# --- the table calibration through a fisheye lens -----------------------------------------------
def test_table_calibration_locates_tags_through_a_fisheye_lens():
    from calib.locate import locate_tags
    from calib.table import calibrate_table, load_layout
    from vision.detect import DetectorConfig, TagDetector
    from vision.render import Effects, Scene, Tag, overhead_pose, render

    layout = load_layout("seed")
    r, t = overhead_pose((230, 0, layout.table_z_mm), 330, tilt_deg=15, tilt_axis_deg=180)
    cam = fisheye_camera().with_pose(r, t)
    extra = [Tag(20 + i, x, y, yaw, 30.0) for i, (x, y, yaw) in
             enumerate([(200, 60, 10), (220, -60, -15), (240, 0, 170), (180, -10, 95)])]
    tags = [Tag(i, g.x_mm, g.y_mm, g.yaw_deg, g.size_mm) for i, g in layout.tags.items()]
    img, truth, _ = render(Scene(tags=tags + extra, table_z_mm=layout.table_z_mm), cam,
                           Effects(noise_sigma=1.0))
    dets = TagDetector(DetectorConfig(quad_decimate=1.0)).detect(img)
    model = CameraModel(cam.K, FE, 640, 480, distortion_model="equidistant")
    cal = calibrate_table(dets, layout, (640, 480), camera=model)
    world = {g["id"]: g["world"] for g in truth["tags"]}
    found = {o.id: o for o in locate_tags(cal, [d for d in dets if d.id >= 20])}
    assert set(found) == {20, 21, 22, 23}
    err = [math.hypot(o.x_mm - world[i][0], o.y_mm - world[i][1]) for i, o in found.items()]
    assert max(err) < 0.5 and cal.max_residual_mm < 0.5
    px = cal.table_to_pixel([world[20]])  # and back to the raw fisheye pixel
    assert np.abs(px - np.asarray(truth["tags"][[g["id"] for g in truth["tags"]].index(20)]
                                  ["center"])).max() < 0.05


def test_arm_calibration_refuses_a_fisheye_model_by_name():
    from calib.armcal import ArmCalibrationError, calibrate_with_arm

    model = CameraModel(K, FE, 640, 480, distortion_model="equidistant")
    with pytest.raises(ArmCalibrationError, match="equidistant"):
        calibrate_with_arm([object()], model, (640, 480))


# --- armsm calibrate camera --model fisheye -----------------------------------------------------
POSES = [((320, 240), 310, 0, 0, 0), ((320, 240), 270, 45, 0, 5), ((320, 240), 270, 45, 90, -5),
         ((190, 140), 300, 35, 45, 10), ((460, 140), 300, 35, 135, -10),
         ((190, 340), 300, 35, -45, -8), ((460, 340), 300, 35, -135, 8),
         ((320, 120), 280, 40, 10, 3), ((320, 360), 280, 40, 190, -3),
         ((170, 240), 280, 40, 100, 90), ((470, 240), 280, 40, -80, -90),
         ((320, 240), 335, 50, 60, 20)]


@pytest.fixture(scope="module")
def board_dir(tmp_path_factory):
    from vision.boards import facing_pose, render_chessboard

    cam, rng = fisheye_camera(), np.random.default_rng(3)
    d = tmp_path_factory.mktemp("fisheye_boards")
    for i, pose in enumerate(POSES):
        r, t = facing_pose(cam, *pose)
        img, _ = render_chessboard(cam, r, t, 10, 7, 25.0, supersample=1, blur_sigma_px=1.0,
                                   noise_sigma=1.0, rng=rng)
        cv2.imwrite(str(d / f"fe{i:02d}.png"), img)
    return d


def ray_error_px(model, margin=0.15):
    """Max angle (times fx) between the model's and the true viewing rays over the inner image
    (``margin`` of each side left out: the boards do not reach the far corners)."""
    from vision.boards import normalized_coords

    u, v = np.meshgrid(np.linspace(640 * margin, 640 * (1 - margin), 30),
                       np.linspace(480 * margin, 480 * (1 - margin), 30))
    px = np.stack([u.ravel(), v.ravel()], 1)
    a = np.hstack([normalized_coords(K, FE, px, fisheye=True), np.ones((len(px), 1))])
    b = np.hstack([model.undistort_points(px), np.ones((len(px), 1))])
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    return float(np.arccos(np.clip(np.sum(a * b, 1), -1, 1)).max() * 330)


@pytest.mark.slow
def test_cli_calibrates_a_fisheye_lens(board_dir, tmp_path):
    from tests.helpers import invoke

    out = tmp_path / "fe.yaml"
    res = invoke("calibrate", "camera", *sorted(board_dir.glob("fe*.png")), "--board", "9x6",
                 "--square", "25", "--model", "fisheye", "-o", out)
    assert res.exit_code == 0, res.output
    assert "distortion k1 k2 k3 k4 (equidistant)" in res.output and "held out" in res.output
    cam = load_camera(out)
    assert cam.distortion_model == "equidistant" and cam.distortion.shape == (4,)
    assert cam.fx == pytest.approx(330, rel=3e-3) and cam.fy == pytest.approx(331, rel=3e-3)
    assert ray_error_px(cam) < 0.5
    # the same views fitted as plumb_bob are far off: the model choice matters
    from calib.intrinsics import calibrate_camera

    pb = calibrate_camera([(p.name, cv2.imread(str(p), 0)) for p in
                           sorted(board_dir.glob("fe*.png"))], (9, 6), 25.0,
                          cross_validate=False)
    assert ray_error_px(pb.model) > 4 * ray_error_px(cam)
