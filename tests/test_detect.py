"""Tests of vision.detect, vision.tag36h11 and ``armsm detect``.

Real photos: ``shared/realdata`` beside the checkout (see its SOURCES.md). Every set with reference
data is compared with it, with the detector settings that produced the reference and the pixel
convention it uses. Most references are outputs of the AprilTag C library (regression data), which
reports points +0.5 px from OpenCV's pixel-centre convention used by vision.detect; only the ViSP
rendered benchmark poses (cMo) are independent ground truth. Not tested against references:
Duckietown ``multiple_tags_test`` / ``sample_test`` (no reference data) and the amarburg *oblique*
photo (upstream only prints its detections; the 2592x3872 images are slow: only the frontal one
is used).
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from vision.detect import DetectorConfig, TagDetector, as_gray
from vision.tag36h11 import black_square_corners, render_tag, tag_bitmap, tag_family_size

REPO = Path(__file__).resolve().parents[1]
REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
needs_realdata = pytest.mark.skipif(
    not REALDATA.is_dir(), reason=f"real data not found at {REALDATA} (shared/ beside the checkout)"
)
AR_DIR = REALDATA / "AprilRobotics_apriltag" / "test" / "data"
VISP_DIR = REALDATA / "lagadic_visp-images" / "AprilTag"
BENCH_DIR = VISP_DIR / "benchmark" / "640x480"
DUCK_DIR = REALDATA / "duckietown_lib-dt-apriltags" / "test" / "test_files"
JULIA_DIR = REALDATA / "JuliaRobotics_AprilTags.jl" / "data"
AMARBURG_DIR = REALDATA / "amarburg_apriltags" / "test" / "data"

#: The C library's coordinates minus OpenCV's (pixel centres at +0.5 in the library).
C_LIB = 0.5
#: ViSP real photo: intrinsics from ViSP's catchAprilTag.cpp, taken as pixel-centre values.
VISP_CAMERA = (615.1674805, 615.1675415, 312.1889954, 243.4373779)


def gray(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    assert image is not None, path
    return image


def match(dets, refs):
    """For each (id, 4x2 corners) reference: the max corner error (px) of its best detection."""
    errors, used = [], set()
    for tag_id, ref in refs:
        best = None
        for k, det in enumerate(dets):
            if det.id == tag_id and k not in used:
                err = float(np.abs(det.corners_array() - ref).max())
                if best is None or err < best[0]:
                    best = (err, k)
        if best is not None and best[0] < 3.0:
            used.add(best[1])
            errors.append(best[0])
    return errors


def rotation_error_deg(r_a: np.ndarray, r_b: np.ndarray) -> float:
    cos = (np.trace(np.asarray(r_a).T @ np.asarray(r_b)) - 1) / 2
    return math.degrees(math.acos(min(1.0, max(-1.0, cos))))


def id_blocks(text: str) -> dict[int, np.ndarray]:
    """ViSP ``36h11_id:_<id>`` blocks -> rows of floats."""
    out: dict[int, list] = {}
    current = None
    for line in text.splitlines():
        line = line.strip()
        if m := re.match(r"36h11_id:_(\d+)", line):
            current = out.setdefault(int(m.group(1)), [])
        elif line:
            current.append([float(v) for v in line.split()])
    return {k: np.array(v) for k, v in out.items()}


# ---------------------------------------------------------------- real photos with references


@needs_realdata
@pytest.mark.parametrize("name", ["33369213973_9d9bb4cc96_c", "34085369442_304b6bafd9_c",
                                  "34139872896_defdb2f8d9_c"])
def test_aprilrobotics_reference_corners(name):
    """AprilRobotics test/data: C library output at quad_decimate 1, refine_edges off, in the C
    convention (OpenCV + 0.5). Tolerance 0.25 px: upstream compares with 0.1 px using the library's
    own pjpeg decoder; OpenCV's libjpeg decodes slightly differently (measured max 0.14 px).
    Finding all 25 tags of 34085369442 needs the real decode_sharpening 0.25 (24 with 0)."""
    refs = []
    for line in (AR_DIR / f"{name}.txt").read_text().splitlines():
        nums = [float(v) for v in re.findall(r"-?\d+(?:\.\d+)?", line)]
        refs.append((int(nums[0]), np.array(nums[1:]).reshape(4, 2) - C_LIB))
    det = TagDetector(quad_decimate=1.0, refine_edges=False, decode_sharpening=0.25)
    dets = det.detect(gray(AR_DIR / f"{name}.jpg"))
    errors = match(dets, refs)
    assert len(errors) == len(refs) == len(dets)
    assert max(errors) < 0.25


@needs_realdata
@pytest.mark.parametrize(("decimate", "tol"), [(1.0, 0.1), (2.0, 0.5)])
def test_visp_real_photo_corners(decimate, tol):
    """ViSP AprilTag.png: ground_truth_detection.txt rows are ``v u`` (row, column) from ViSP's
    AprilTag detector (C convention). Measured 0.04 px at decimate 1, 0.27 px at decimate 2;
    ViSP's own test tolerance is 0.5 px."""
    refs = [(i, rows[:, ::-1] - C_LIB)
            for i, rows in id_blocks((VISP_DIR / "ground_truth_detection.txt").read_text()).items()]
    dets = TagDetector(quad_decimate=decimate).detect(gray(VISP_DIR / "AprilTag.png"))
    errors = match(dets, refs)
    assert len(errors) == len(refs) == 12
    assert max(errors) < tol


@needs_realdata
def test_visp_real_photo_pose():
    """ViSP ground_truth_pose.txt: ``tx ty tz tux tuy tuz`` (m, theta-u) in ViSP's tag frame, which
    is ours (x right, y up, z out of the face). Tag 53 mm. Measured 0.75 mm / 0.09 deg; ViSP fed
    C-convention corners with these cx, cy (a 0.5 px shift, ~0.45 mm at 0.5 m) and used another
    pose method (HOMOGRAPHY_VIRTUAL_VS), so 1 mm / 0.25 deg."""
    ref = id_blocks((VISP_DIR / "ground_truth_pose.txt").read_text())
    dets = TagDetector(quad_decimate=1.0).detect(
        gray(VISP_DIR / "AprilTag.png"), camera=VISP_CAMERA, tag_size_mm=53.0
    )
    assert {d.id for d in dets} == set(ref)
    for d in dets:
        t_ref = ref[d.id][0, :3] * 1000.0
        r_ref, _ = cv2.Rodrigues(ref[d.id][0, 3:])
        assert np.linalg.norm(np.array(d.pose.t_mm) - t_ref) < 1.0, d.id
        assert rotation_error_deg(d.pose.R, r_ref) < 0.25, d.id


def _bench_refs() -> dict[int, np.ndarray]:
    lines = [ln.split() for ln in (BENCH_DIR / "corners_tag36_11.txt").read_text().splitlines()
             if ln.strip()]
    return {int(lines[i][0]): np.array(lines[i + 1:i + 5], dtype=float)
            for i in range(0, len(lines), 5)}


def _bench_image() -> np.ndarray:
    # RGBA PNG; the reference was made after OpenCV's BGR -> gray: exercise the BGR input path.
    image = cv2.imread(str(BENCH_DIR / "tag36_11_640x480.png"), cv2.IMREAD_COLOR)
    assert image is not None and image.ndim == 3
    return image


@needs_realdata
def test_visp_benchmark_corners():
    """corners_tag36_11.txt: ``x y`` from the original AprilTag 3 library (C convention), here
    reproduced at decimate 1 with refine_edges (measured max 0.000 px): tolerance 0.01 px."""
    refs = [(i, c - C_LIB) for i, c in _bench_refs().items()]
    dets = TagDetector(quad_decimate=1.0).detect(_bench_image())
    errors = match(dets, refs)
    assert len(errors) == len(refs) == 5
    assert max(errors) < 0.01


@needs_realdata
def test_visp_benchmark_pose_vs_renderer():
    """cMo_<id>.txt: the renderer's camera <- tag pose (m), the only independent ground truth.

    ViSP's tag frame is AprilTag's estimate_tag_pose frame turned 180 deg about x, i.e. our frame,
    so R compares directly. The renderer's cx = 320, cy = 240 (W/2, H/2) is a pixel-*corner*
    value: reprojecting the cMo corners fits the image best with cx, cy = 319.5, 239.5 in the
    pixel-centre convention (max 0.16-0.48 px, against 0.66-0.98 px with 320, 240). Tags 0-2 are
    200 mm, 3-4 are 100 mm, at 1.6-3.0 m. Measured: 0.7 % of the range, 0.29 deg."""
    camera = (700.0, 700.0, 319.5, 239.5)
    det = TagDetector(quad_decimate=1.0)
    image = _bench_image()
    for tag_id in range(5):
        size = 200.0 if tag_id <= 2 else 100.0
        (d,) = [x for x in det.detect(image, camera=camera, tag_size_mm=size) if x.id == tag_id]
        cmo = np.loadtxt(BENCH_DIR / f"cMo_{tag_id}.txt")
        t_ref = cmo[:3, 3] * 1000.0
        assert np.linalg.norm(np.array(d.pose.t_mm) - t_ref) < 0.01 * np.linalg.norm(t_ref)
        assert rotation_error_deg(d.pose.R, cmo[:3, :3]) < 0.5
        assert np.allclose(d.pose.matrix()[:3, 3], d.pose.t_mm)


@needs_realdata
def test_juliarobotics_centres():
    """tagtest_refpoints_TRANSCRIBED.txt: centres as ``c_y c_x`` from the C library (C convention)
    with the default detector (decimate 2, refine_edges); the Julia test uses atol 0.5 px.
    Measured max 0.12 px: tolerance 0.25 px."""
    ref = np.loadtxt(JULIA_DIR / "tagtest_refpoints_TRANSCRIBED.txt")[:, ::-1] - C_LIB
    dets = TagDetector().detect(gray(JULIA_DIR / "tagtest.jpg"))
    assert sorted(d.id for d in dets) == [5, 6, 9]
    centres = np.array([d.center for d in dets])
    for r in ref:
        assert np.min(np.abs(centres - r).max(axis=1)) < 0.25


@needs_realdata
def test_duckietown_rotation_yaw():
    """Rotation set: yaw (deg) = the number in the file name (hand-placed robot, test_info.yaml
    K, tag 65 mm). The yaw is the tag's turn about its own vertical (y) axis relative to the camera,
    atan2(R[0, 2], R[0, 0]) for our tag frame, which does not depend on the camera's pitch.
    Upstream tolerance 5 deg (am_r); measured max 4.7 deg, 15/15 found."""
    info = yaml.safe_load((DUCK_DIR / "test_info.yaml").read_text())["rotation_test"]
    k = info["K"]
    det = TagDetector()
    assert len(info["files"]) == 15
    for name in info["files"]:
        yaw = float(re.search(r"rotation_(-?\d+)\.png", name).group(1))
        dets = det.detect(gray(DUCK_DIR / name), camera=(k[0], k[4], k[2], k[5]),
                          tag_size_mm=info["tag_size"] * 1000.0)
        assert len(dets) == 1, name
        r = np.array(dets[0].pose.R)
        assert abs(math.degrees(math.atan2(r[0, 2], r[0, 0])) - yaw) < 5.0, name
        assert dets[0].pose.t_mm[2] > 0


@needs_realdata
def test_amarburg_sheet_ids():
    """Frontal 80-tag sheet (2592x3872; the only big image used): the transcribed 10 x 8 id grid.
    Upstream asserts 80 detections; measured 80/80 at decimate 2, no foreign ids."""
    expected = {int(v) for line in
                (AMARBURG_DIR / "test_36h11_expected_ids_TRANSCRIBED.txt").read_text().splitlines()
                if not line.startswith("#") for v in line.split()}
    dets = TagDetector().detect(gray(AMARBURG_DIR / "test_36h11_greyscale.jpg"))
    assert len(expected) == 80
    assert sorted(d.id for d in dets) == sorted(expected)


# ---------------------------------------------------------------- rendered tags


def test_tag_bitmaps_structure():
    assert tag_family_size() == 587 == len(cv2.aruco.getPredefinedDictionary(
        cv2.aruco.DICT_APRILTAG_36h11).bytesList)
    bm = tag_bitmap(0)
    assert bm.shape == (10, 10) and bm.dtype == np.uint8 and set(np.unique(bm)) == {0, 1}
    ring = np.ones((10, 10), bool)
    ring[1:-1, 1:-1] = False
    assert bm[ring].all()  # white outer ring
    inner = np.ones((8, 8), bool)
    inner[1:-1, 1:-1] = False
    assert not bm[1:-1, 1:-1][inner].any()  # black ring
    assert np.array_equal(render_tag(0, 1), bm * 255)
    assert render_tag(3, 5, border_cells=2).shape == (60, 60)
    for bad in (-1, 587, 1.5, True):
        with pytest.raises(ValueError):
            tag_bitmap(bad)


def test_all_tag_bitmaps_decode_upright():
    """Every id decodes as itself, and corners[0] is the bottom-left of the upright bitmap (a
    bitmap rotated by 90/180/270 deg would still decode, with the corners 48 px away)."""
    det = TagDetector(quad_decimate=1.0)
    cell, border = 6, 2
    expected = black_square_corners(cell, border)
    for tag_id in range(tag_family_size()):
        dets = det.detect(render_tag(tag_id, cell, border))
        assert [d.id for d in dets] == [tag_id]
        assert np.abs(dets[0].corners_array() - expected).max() < 0.5, tag_id
        assert dets[0].hamming == 0
        assert abs(dets[0].angle_deg) < 0.5


def _warp_tag(tag_id: int, corners: np.ndarray) -> np.ndarray:
    """640x480 image of the tag whose black square has these corners (pixel-centre convention,
    AprilTag order), rendered 4x supersampled and reduced with INTER_AREA."""
    cell, border = 16, 2
    # low-res pixel centre x maps to high-res 4 x + 1.5 under a 4x INTER_AREA reduction
    h = cv2.getPerspectiveTransform(black_square_corners(cell, border).astype(np.float32),
                                    (corners * 4 + 1.5).astype(np.float32))
    hi = cv2.warpPerspective(render_tag(tag_id, cell, border), h, (2560, 1920),
                             flags=cv2.INTER_LINEAR, borderValue=255)
    return cv2.resize(hi, (640, 480), interpolation=cv2.INTER_AREA)


def _warped_tag(rng, tag_id):
    """A tag under a random homography, and its ground-truth corners."""
    centre = rng.uniform([200, 150], [440, 330])
    size = rng.uniform(60, 160)
    a = rng.uniform(0, 2 * np.pi)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    square = np.array([[-1, 1], [1, 1], [1, -1], [-1, -1]]) * size / 2
    corners = square @ rot.T + centre + rng.uniform(-0.12 * size, 0.12 * size, (4, 2))
    return _warp_tag(tag_id, corners), corners


@pytest.mark.parametrize("decimate", [1.0, 2.0])
def test_warped_tags_exact_corners(decimate):
    """Corners match the projected geometry within 0.3 px (measured 0.18 / 0.21 px), with no
    bias (a wrong half-pixel convention would show as a 0.5 px mean offset)."""
    rng = np.random.default_rng(7)
    det = TagDetector(quad_decimate=decimate)
    errors = []
    for _ in range(12):
        tag_id = int(rng.integers(0, tag_family_size()))
        image, truth = _warped_tag(rng, tag_id)
        (d,) = det.detect(image)
        assert d.id == tag_id
        errors.append(d.corners_array() - truth)
        dx, dy = truth[1] - truth[0]
        angle_err = (d.angle_deg - math.degrees(math.atan2(dy, dx)) + 180) % 360 - 180
        assert abs(angle_err) < 0.5
    errors = np.array(errors)
    assert np.abs(errors).max() < 0.3
    assert np.abs(errors.reshape(-1, 2).mean(axis=0)).max() < 0.03


def test_pose_of_rendered_tag():
    """A tag rendered through a known pinhole camera (cx, cy pixel-centre) at a known pose: the
    pose comes back in our tag frame (x right, y up, z out of the face) and the principal point
    is converted right (a 0.5 px slip would move t by 0.6 mm here). Oblique views: measured
    < 0.1 mm, 0.13 deg. A tag facing the camera squarely is the known weak case of the C library's
    pose (tilt barely changes the image): measured 2 mm in z and 1.2 deg, so 3 mm / 2 deg there."""
    fx, fy, cx, cy = 500.0, 500.0, 319.5, 239.5
    size = 100.0
    half = size / 2
    tag_pts = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]])
    det = TagDetector()
    cases = [((2.9, 0.3, -0.2), (-80.0, 40.0, 650.0), 0.25, 0.5),
             ((2.7, -0.4, 0.5), (60.0, -50.0, 550.0), 0.25, 0.5),
             ((np.pi, 0.0, 0.0), (0.0, 0.0, 600.0), 3.0, 2.0)]  # frontal
    for rvec, t, t_tol, r_tol in cases:
        r, _ = cv2.Rodrigues(np.array(rvec))
        cam_pts = tag_pts @ r.T + np.array(t)
        px = np.column_stack([fx * cam_pts[:, 0] / cam_pts[:, 2] + cx,
                              fy * cam_pts[:, 1] / cam_pts[:, 2] + cy])
        (d,) = det.detect(_warp_tag(9, px), camera=(fx, fy, cx, cy), tag_size_mm=size)
        assert np.abs(d.corners_array() - px).max() < 0.3
        assert np.linalg.norm(np.array(d.pose.t_mm) - t) < t_tol
        assert rotation_error_deg(d.pose.R, r) < r_tol


def test_angle_sign_clockwise_positive():
    image = np.pad(render_tag(1, 8, 2), 20, constant_values=255)
    det = TagDetector()
    assert abs(det.detect(image)[0].angle_deg) < 0.5
    turned = np.ascontiguousarray(np.rot90(image, k=-1))  # 90 deg clockwise on screen
    assert abs(det.detect(turned)[0].angle_deg - 90.0) < 0.5


# ---------------------------------------------------------------- inputs and settings


def test_bgr_and_noncontiguous_inputs_match_gray():
    image = np.pad(render_tag(4, 8, 2), 30, constant_values=255)
    det = TagDetector()
    ref = det.detect(image, timestamp=12.5)
    assert ref[0].timestamp == 12.5 and ref[0].family == "tag36h11"
    bgr = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    strided = np.repeat(image, 2, axis=1)[:, ::2]
    assert not strided.flags["C_CONTIGUOUS"]
    for other in (bgr, strided):
        assert det.detect(other, timestamp=12.5) == ref


@pytest.mark.parametrize(("image", "words"), [
    (None, "None"),
    (np.zeros((50, 50), np.float32), "uint8"),
    (np.zeros((50, 50), np.int16), "uint8"),
    (np.zeros((2, 50, 50, 3), np.uint8), "shape"),
    (np.zeros((50, 50, 4), np.uint8), "shape"),
    (np.zeros((0, 0), np.uint8), "empty"),
    (np.zeros((0, 10), np.uint8), "empty"),
    ([[0, 1], [1, 0]], "numpy"),
])
def test_bad_images_raise_clear_errors(image, words):
    with pytest.raises(ValueError, match=words):
        TagDetector().detect(image)
    with pytest.raises(ValueError, match=words):
        as_gray(image)


def test_bad_settings_and_arguments():
    with pytest.raises(ValueError, match="family"):
        DetectorConfig(family="tag36h11 tag25h9")
    with pytest.raises(ValueError, match="quad_decimate"):
        DetectorConfig(quad_decimate=0.5)
    with pytest.raises(ValueError):
        TagDetector(DetectorConfig(), threads=2)
    det = TagDetector()
    image = np.full((60, 60), 255, np.uint8)
    with pytest.raises(ValueError, match="both"):
        det.detect(image, camera=(500, 500, 30, 30))
    with pytest.raises(ValueError, match="fx, fy, cx, cy"):
        det.detect(image, camera=(500, 500, 30), tag_size_mm=50)
    with pytest.raises(ValueError, match="tag_size_mm"):
        det.detect(image, camera=(500, 500, 30, 30), tag_size_mm=-1)
    with pytest.raises(ValueError, match="roi"):
        det.detect(image, roi=(10, 10, 5, 20))
    assert det.detect(image, roi=(100, 100, 200, 200)) == []  # outside the image


def test_decode_sharpening_really_set():
    det = TagDetector(decode_sharpening=0.25)
    assert det._native.det.tag_detector_ptr.contents.decode_sharpening == 0.25


def test_min_white_black_diff_reaches_the_library():
    """The setting is written into the C detector's quad threshold parameters: at 255 (no
    region's grey range is that large) nothing is found; at 5 (the library's) and at 10 (ours) a
    noisy tag is found with the same corners."""
    rng = np.random.default_rng(3)
    tag = np.pad(render_tag(7, 8, 3), 60, constant_values=255).astype(float)
    image = np.clip(tag * 0.7 + 40 + rng.normal(0, 1.5, tag.shape), 0, 255).astype(np.uint8)
    found = {wb: TagDetector(quad_decimate=1.0, min_white_black_diff=wb).detect(image)
             for wb in (5, 10, 255)}
    assert [d.id for d in found[5]] == [d.id for d in found[10]] == [7]
    assert np.allclose(found[5][0].corners_array(), found[10][0].corners_array(), atol=1e-9)
    assert found[255] == []
    assert DetectorConfig().min_white_black_diff == 10
    for bad in (-1, 1.5, True, "10"):
        with pytest.raises(ValueError, match="min_white_black_diff"):
            DetectorConfig(min_white_black_diff=bad)


@needs_realdata
@pytest.mark.parametrize("decimate", [1.0, 2.0])
def test_min_white_black_diff_10_finds_what_5_finds_on_real_photos(decimate):
    """Every real photo with tags: the default 10 finds the tags the library's 5 finds, with the
    same corners (benchmarks/bench_detect_real.py prints the counts and times)."""
    paths = ([VISP_DIR / "AprilTag.png", BENCH_DIR / "tag36_11_640x480.png",
              JULIA_DIR / "tagtest.jpg"] + sorted(AR_DIR.glob("*.jpg"))
             + sorted(DUCK_DIR.glob("test_image_multiple_*.png")))
    five = TagDetector(quad_decimate=decimate, min_white_black_diff=5)
    ten = TagDetector(quad_decimate=decimate)
    total = 0
    for path in paths:
        image = gray(path)
        a = sorted(five.detect(image), key=lambda d: (d.id, d.center))
        b = sorted(ten.detect(image), key=lambda d: (d.id, d.center))
        assert [d.id for d in a] == [d.id for d in b], path.name
        for x, y in zip(a, b, strict=True):
            assert np.abs(x.corners_array() - y.corners_array()).max() < 1e-6, path.name
        total += len(a)
    assert total > 60


def test_other_families():
    assert TagDetector(family="tag16h5").settings.family == "tag16h5"
    image = np.pad(render_tag(2, 8, 2), 30, constant_values=255)
    assert TagDetector(family="tag25h9").detect(image) == []


@pytest.mark.slow
def test_detector_lifecycle_and_tiny_images_exit_cleanly():
    """Creating and dropping detectors, releasing them and exiting must not crash (the binding's
    __del__ frees the family before the detector); tiny images used to segfault the library."""
    script = textwrap.dedent("""
        import gc
        import numpy as np
        from vision.detect import TagDetector, release_detectors
        from vision.tag36h11 import render_tag
        image = np.pad(render_tag(5, 6, 2), 20, constant_values=255)
        for i in range(6):
            det = TagDetector(quad_decimate=1.0 + i % 3, decode_sharpening=0.1 * i)
            assert [d.id for d in det.detect(image)] == [5]
            del det
            gc.collect()
        kept = TagDetector()
        release_detectors()
        assert [d.id for d in kept.detect(image)] == [5]  # rebuilt after release
        for dec in (1.0, 1.5, 2.0, 4.0):
            det = TagDetector(quad_decimate=dec)
            for h in range(1, 12):
                for w in range(1, 12):
                    det.detect(np.zeros((h, w), np.uint8))
                    det.detect(np.full((h, w), 255, np.uint8))
        print("ok")
    """)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run([sys.executable, "-c", script], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "ok"


# ---------------------------------------------------------------- region of interest


@needs_realdata
def test_roi_matches_full_frame():
    """Detecting in a window around a tag gives its full-frame result (within 0.05 px; measured
    3e-5 px here with the tag >= 16 px inside the window at decimate 2). Caveat: the C library's
    result also depends on the image size through the order of cluster points, so on some
    small JPEG tags a crop moves corners by up to ~0.15 px."""
    image = gray(VISP_DIR / "AprilTag.png")
    det = TagDetector()
    full = det.detect(image, camera=VISP_CAMERA, tag_size_mm=53.0)
    rng = np.random.default_rng(11)
    for ref in full:
        c = ref.corners_array()
        for _ in range(3):
            m = rng.integers(16, 48, 4)
            roi = (c[:, 0].min() - m[0], c[:, 1].min() - m[1],
                   c[:, 0].max() + m[2], c[:, 1].max() + m[3])
            found = [d for d in det.detect(image, camera=VISP_CAMERA, tag_size_mm=53.0, roi=roi)
                     if d.id == ref.id]
            assert len(found) == 1
            assert np.abs(found[0].corners_array() - c).max() < 0.05
            assert np.abs(np.array(found[0].center) - ref.center).max() < 0.05
            assert np.abs(np.array(found[0].pose.t_mm) - ref.pose.t_mm).max() < 0.05
    # a window holding no tag centre gives nothing
    assert det.detect(image, roi=(0, 400, 60, 480)) == []


# ---------------------------------------------------------------- CLI


def _invoke(args: list[str]):
    from cli.main import cli  # here, so the vision tests do not depend on every CLI module

    return CliRunner().invoke(cli, args)


@needs_realdata
def test_cli_text_output():
    result = _invoke(["detect", str(JULIA_DIR / "tagtest.jpg")])
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert lines[0].endswith(": 3 tags")
    assert [ln.split()[1] for ln in lines[1:]] == ["5", "6", "9"]
    assert all("center (" in ln and ln.count("(") == 5 for ln in lines[1:])


@needs_realdata
def test_cli_json_and_pose(tmp_path):
    cam = tmp_path / "camera.yaml"
    fx, fy, cx, cy = VISP_CAMERA
    cam.write_text(yaml.safe_dump({
        "image_width": 640, "image_height": 480, "camera_name": "visp",
        "camera_matrix": {"rows": 3, "cols": 3, "data": [fx, 0, cx, 0, fy, cy, 0, 0, 1]},
        "distortion_model": "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": 5, "data": [0, 0, 0, 0, 0]},
    }))
    images = [str(VISP_DIR / "AprilTag.png"), str(JULIA_DIR / "tagtest.jpg")]
    result = _invoke(["detect", "--json", *images])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert [entry["image"] for entry in doc] == images
    assert [len(entry["tags"]) for entry in doc] == [12, 3]
    tag = doc[0]["tags"][0]
    assert {"id", "center", "corners", "decision_margin", "angle_deg"} <= set(tag)
    assert "pose" not in tag
    assert np.array(tag["corners"]).shape == (4, 2) and len(tag["center"]) == 2

    result = _invoke(["detect", "--json", "--decimate", "1", "--camera", str(cam),
                                    "--tag-size", "53", images[0]])
    assert result.exit_code == 0, result.output
    tags = {t["id"]: t for t in json.loads(result.stdout)[0]["tags"]}
    ref = id_blocks((VISP_DIR / "ground_truth_pose.txt").read_text())[8][0, :3] * 1000.0
    assert np.linalg.norm(np.array(tags[8]["pose"]["t_mm"]) - ref) < 1.0
    assert np.array(tags[8]["pose"]["R"]).shape == (3, 3)


def test_cli_missing_file_one_line(tmp_path):
    good = tmp_path / "tag.png"
    cv2.imwrite(str(good), np.pad(render_tag(3, 8, 2), 30, constant_values=255))
    for args in (["detect", str(tmp_path / "missing.png")],
                 ["detect", "--json", str(good), str(tmp_path / "missing.png")]):
        result = _invoke(args)
        assert result.exit_code != 0
        assert result.stdout == ""
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("armsm: error: ")
        assert "missing.png" in lines[0] and "Traceback" not in result.stderr
    result = _invoke(["detect", "--json", str(good)])
    assert result.exit_code == 0
    assert [t["id"] for t in json.loads(result.stdout)[0]["tags"]] == [3]
    result = _invoke(["detect", "--tag-size", "50", str(good)])
    assert result.exit_code == 2  # --tag-size without --camera: usage error
    bad_cam = tmp_path / "cam.yaml"
    bad_cam.write_text("camera_matrix: {rows: 3, cols: 3, data: [1, 2]}\n")
    result = _invoke(["detect", "--camera", str(bad_cam), "--tag-size", "50", str(good)])
    assert result.exit_code == 1
    assert result.stderr.startswith(f"armsm: error: {bad_cam}: ")  # names the file and problem
    assert len(result.stderr.strip().splitlines()) == 1
