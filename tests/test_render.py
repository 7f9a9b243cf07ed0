"""The scene renderer and the sim:// camera: geometry against exact ground truth."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import hal
from hal.camera import CameraError
from vision.detect import DetectorConfig, TagDetector
from vision.render import (
    Brick,
    Effects,
    PinholeCamera,
    Scene,
    Tag,
    look_at,
    overhead_pose,
    render,
    scene_from_dict,
)

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
DIST = (-0.25, 0.08, 0.001, -0.001, 0.0)


def camera(tilt=0.0, dist=(0, 0, 0, 0, 0), height=500.0):
    r, t = overhead_pose((200, 0, 0), height, tilt_deg=tilt, tilt_axis_deg=30)
    return PinholeCamera(600, 600, 319.5, 239.5, 640, 480, dist=dist).with_pose(r, t)


SCENE = Scene(tags=[Tag(0, 150, 150, 0), Tag(4, 150, -150, 30), Tag(3, 250, 50, -60)],
              bricks=[Brick("red", 220, -40, 20), Brick("white", 180, 60, 70)])


def test_straight_down_orientation():
    """Looking down with up = +x: world +x is up in the image and +y to the left."""
    cam = camera()
    o, px, py = cam.project(np.array([[200, 0, 0], [210, 0, 0], [200, 10, 0.0]]))
    assert o == pytest.approx([319.5, 239.5])
    assert px[1] < o[1] and px[0] == pytest.approx(o[0])
    assert py[0] < o[0] and py[1] == pytest.approx(o[1])


@pytest.mark.parametrize(("tilt", "dist"), [(0.0, (0, 0, 0, 0, 0)), (20.0, DIST)])
@pytest.mark.slow
def test_detected_corners_match_truth(tilt, dist):
    img, truth, _ = render(SCENE, camera(tilt, dist), Effects(noise_sigma=1.0))
    dets = {d.id: d for d in TagDetector(DetectorConfig(quad_decimate=1.0)).detect(img)}
    assert set(dets) == {0, 3, 4}
    for t in truth["tags"]:
        err = np.abs(np.asarray(dets[t["id"]].corners) - np.asarray(t["corners"])).max()
        assert err < 0.5, (t["id"], err)  # corner order and pixel-centre convention agree


def test_tag_yaw_seen_from_straight_above():
    """Straight down with +x up in the image: a tag at yaw 0 has its +x axis pointing up on
    screen, and yaw rotates it counter-clockwise as seen from above (= on screen here)."""
    for yaw in (0.0, 30.0, -60.0):
        img, truth, _ = render(Scene(tags=[Tag(7, 200, 0, yaw)]), camera())
        c = np.asarray(truth["tags"][0]["corners"])
        ex = c[1] - c[0]
        screen = math.degrees(math.atan2(-ex[1], ex[0]))  # CCW on screen, v points down
        assert screen == pytest.approx(90.0 + yaw, abs=1e-6)


def test_brick_colour_and_occlusion():
    scene = Scene(tags=[Tag(1, 200, 0, 0, size_mm=40)], bricks=[Brick("red", 200, 0, 0)])
    img, truth, _ = render(scene, camera(), supersample=1)
    u, v = np.rint(truth["bricks"][0]["center"]).astype(int)
    b, g, r = img[v, u].astype(int)
    assert r > 120 and b < 80 and g < 80  # the brick hides the tag under it


def test_depth_is_distance_along_the_optical_axis():
    scene = Scene(tags=[Tag(2, 0, 0, 0, z_mm=40)], bricks=[Brick("black", 60, 60, 0,
                                                                  height_mm=25)])
    r, t = overhead_pose((0, 0, 0), 300)
    cam = PinholeCamera(480, 480, 319.5, 239.5, 640, 480).with_pose(r, t)
    _, truth, depth = render(scene, cam, depth=True)
    assert depth.dtype == np.uint16
    u, v = np.rint(truth["tags"][0]["center"]).astype(int)
    assert depth[v, u] == 260
    ub, vb = np.rint(truth["bricks"][0]["center"]).astype(int)
    assert depth[vb, ub] == 275
    assert depth[5, 5] == 300  # the table off-axis: z along the axis, not the ray length


def test_depth_holes():
    _, _, depth = render(Scene(), camera(), Effects(depth_holes=0.2), depth=True)
    assert 0.15 < np.mean(depth == 0) < 0.25


def test_truth_visibility_and_motion():
    scene = Scene(tags=[Tag(9, 200, 0, 0, velocity_mm_s=(100, 0)), Tag(8, 2000, 0, 0)])
    truth = render(scene, camera(), supersample=1)[1]
    assert [t["visible"] for t in truth["tags"]] == [True, False]
    later = scene.at(0.5)
    assert later.tags[0].x_mm == pytest.approx(250) and later.tags[1].x_mm == 2000


def test_rendering_is_deterministic():
    a = render(SCENE, camera(), Effects(noise_sigma=3), rng=np.random.default_rng(5))[0]
    b = render(SCENE, camera(), Effects(noise_sigma=3), rng=np.random.default_rng(5))[0]
    assert np.array_equal(a, b)


def test_effects_change_the_image():
    base = render(SCENE, camera())[0].astype(float)
    dim = render(SCENE, camera(), Effects(gain=0.5))[0].astype(float)
    assert dim.mean() == pytest.approx(base.mean() * 0.5, rel=0.02)
    blurred = render(SCENE, camera(), Effects(motion_px=(8, 0)))[0].astype(float)
    assert np.abs(np.diff(blurred, axis=1)).mean() < np.abs(np.diff(base, axis=1)).mean()


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        ({"tags": [{"id": 1, "x_mm": 0, "y_mm": 0, "colour": "x"}]}, "unknown key"),
        ({"bricks": [{"color": "mauve", "x_mm": 0, "y_mm": 0}]}, "unknown brick colour"),
    ],
)
def test_bad_scene_documents(doc, message):
    with pytest.raises(ValueError, match=message):
        scene_from_dict(doc)


def test_look_at_rejects_degenerate_poses():
    with pytest.raises(ValueError):
        look_at((0, 0, 100), (0, 0, 100))
    with pytest.raises(ValueError):
        look_at((0, 0, 100), (0, 0, 0), up=(0, 0, 1))


def test_sim_camera_from_the_fixture_scene():
    cam = hal.open_camera(f"sim://{FIXTURES / 'scenes' / 'moving_tag.yaml'}?frames=3")
    frames = list(cam)
    assert [f.index for f in frames] == [0, 1, 2]
    assert frames[1].timestamp == pytest.approx(1 / 30)
    assert frames[0].depth is not None and frames[0].truth["tags"][0]["id"] == 5
    x0 = frames[0].truth["tags"][0]["world"][0]
    x2 = frames[2].truth["tags"][0]["world"][0]
    assert x2 - x0 == pytest.approx(-20 * 2 / 30)


@pytest.mark.parametrize(("text", "message"), [
    ("version: 2\ncamera: {}\n", "version 2"),
    ("tags: []\n", "no 'camera'"),
    ("camera: {fx: 1}\n", "missing"),
    ("[1, 2]\n", "not a mapping"),
])
def test_bad_scene_files(tmp_path, text, message):
    path = tmp_path / "s.yaml"
    path.write_text(text)
    with pytest.raises(CameraError, match=message):
        hal.open_camera(f"sim://{path}")


def test_committed_fixtures_replay_with_truth():
    """The committed recordings (python fixtures/generate.py) replay with their ground truth."""
    cam = hal.open_camera(f"recorded://{FIXTURES / 'recorded' / 'moving_tag'}")
    frames = list(cam)
    assert len(frames) == 30 and frames[0].depth.dtype == np.uint16
    det = TagDetector(DetectorConfig(quad_decimate=1.0))
    for f in frames[::10]:
        (d,) = det.detect(f.image)
        err = np.abs(np.asarray(d.corners) - np.asarray(f.truth["tags"][0]["corners"])).max()
        assert err < 0.6


def test_tag_corners_by_hand():
    """``vision.tags.tag_corners``: AprilTag order (bottom-left, bottom-right, top-right,
    top-left) about the centre, the tag's +x at ``yaw_deg`` counter-clockwise from +x; the
    renderer places a tag's black square there (at the table, or at its own height)."""
    from vision.render import tag_corners_world
    from vision.tags import tag_corners

    c = tag_corners(100.0, 50.0, 0.0, 20.0, 5.0)
    assert np.allclose(c, [[90, 40, 5], [110, 40, 5], [110, 60, 5], [90, 60, 5]])
    c90 = tag_corners(100.0, 50.0, 90.0, 20.0)
    assert np.allclose(c90, [[110, 40, 0], [110, 60, 0], [90, 60, 0], [90, 40, 0]])
    tag = Tag(2, 120.0, -30.0, 33.0, 25.0)
    assert np.array_equal(tag_corners_world(tag, 7.0), tag_corners(120.0, -30.0, 33.0, 25.0, 7.0))
    raised = Tag(2, 120.0, -30.0, 33.0, 25.0, z_mm=40.0)
    assert np.all(tag_corners_world(raised, 7.0)[:, 2] == 40.0)


def test_camera_rays_are_the_undistorted_pixel_directions():
    """``camera_rays``: unit rays (camera frame) whose projection through the camera model is
    the sample's pixel (distortion included); cached and read-only."""
    import cv2

    from vision.render import camera_rays

    cam = PinholeCamera(300, 310, 40.0, 29.5, 80, 60, dist=DIST)
    rays = camera_rays(cam, 2)
    assert rays.shape == (120, 160, 3) and not rays.flags.writeable
    assert np.allclose(np.linalg.norm(rays, axis=2), 1.0)
    assert camera_rays(cam, 2) is rays
    pick = [(0, 0), (59, 137), (119, 159), (60, 80)]
    uv, _ = cv2.projectPoints(np.array([rays[i, j] for i, j in pick]).reshape(-1, 1, 3),
                              np.zeros(3), np.zeros(3), cam.K, np.asarray(DIST, float))
    want = [((j + 0.5) / 2 - 0.5, (i + 0.5) / 2 - 0.5) for i, j in pick]
    assert np.allclose(uv.reshape(-1, 2), want, atol=1e-6)
