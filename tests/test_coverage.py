"""Camera calibration coverage: an in-sample RMS of 0.03 px says nothing about a model fitted to
three boards in the middle of the image; coverage, held-out errors and the estimated error at the
image corners do, and ``armsm calibrate camera`` warns and refuses on them.

Measured (rendered boards, ``tests/test_intrinsics.py``'s camera, k1 = -0.25): three central
views fit to 0.026 px RMS, cover 9 of 25 cells and no image corner; the estimated corner error is
3.2 px where the true one is 3.9 px. Twelve views spread over the image: 25 of 25 cells, tilts
0-50 deg, estimated corner error 0.29 px (true 0.13 px).
"""

from __future__ import annotations

import numpy as np
import pytest

from calib.intrinsics import (
    COVERAGE_LIMITS,
    Coverage,
    assess,
    calibrate_camera,
    cells_of,
    coverage_of,
)
from tests.helpers import invoke
from tests.test_intrinsics import BOARD, CAM, POSES, SQUARE, model_difference, render

CENTRAL = [((320, 240), 520, 0, 0, 0), ((320, 240), 450, 45, 0, 5), ((320, 240), 450, 45, 90, -5)]


@pytest.fixture(scope="module")
def central():
    rng = np.random.default_rng(5)
    return [(f"c{i}.png", render(CAM, p, rng=rng)[0]) for i, p in enumerate(CENTRAL)]


@pytest.fixture(scope="module")
def spread():
    rng = np.random.default_rng(3)
    return [(f"s{i:02d}.png", render(CAM, p, rng=rng)[0]) for i, p in enumerate(POSES)]


def test_cells_and_map():
    pts = np.array([[0, 0], [639, 479], [320, 240], [-0.5, 100]])
    assert cells_of(pts, (640, 480), (5, 5)) == {(0, 0), (4, 4), (2, 2), (0, 1)}
    cov = coverage_of([pts], (640, 480), [np.zeros(3)], (5, 5))
    assert cov.corner_cells == 2 and cov.tilts_deg == [0.0] and len(cov.missing) == 21
    assert cov.map().splitlines() == ["#....", "#....", "..#..", ".....", "....#"]
    tilted = coverage_of([pts], (640, 480), [np.array([np.radians(30), 0, 0])])
    assert tilted.tilts_deg[0] == pytest.approx(30.0)


def test_three_central_views_fit_well_and_are_refused(central):
    res = calibrate_camera(central, BOARD, SQUARE)
    assert res.rms_px < 0.05  # in-sample, it looks perfect...
    true_corner = model_difference(res.model)
    assert true_corner > 2.0  # ...but it is px wrong at the image corners
    assert res.coverage.corner_cells == 0 and res.coverage.fraction < COVERAGE_LIMITS.min_cells
    assert 0.5 * true_corner < res.corner_error_px < 2.0 * true_corner
    assert [n for n, _ in res.held_out] == ["c0.png", "c1.png", "c2.png"]
    assert all(e > 0 for _, e in res.held_out) and res.held_out_rms_px > res.rms_px
    warnings, refusal = assess(res)
    assert any("image corners" in w for w in warnings) and any("3 views" in w for w in warnings)
    assert refusal is not None and "cover only 36%" in refusal and "--force" in refusal


@pytest.mark.slow
def test_spread_views_pass_without_warnings(spread):
    res = calibrate_camera(spread, BOARD, SQUARE)
    cov = res.coverage
    assert cov.fraction == 1.0 and cov.corner_cells == 4 and cov.views == 12
    assert cov.tilt_spread_deg > 40 and res.corner_error_px < COVERAGE_LIMITS.warn_corner_error_px
    assert abs(res.held_out_rms_px - res.rms_px) < 0.02  # held out ~ in sample: not overfitted
    assert assess(res) == ([], None)


def test_assess_names_each_shortfall():
    cov = Coverage((5, 5), {(i, j) for i in range(5) for j in range(2)}, [10.0, 12.0], [0.1, 0.1])
    res = type("R", (), {"coverage": cov, "corner_error_px": 9.0})()
    warnings, refusal = assess(res)
    text = " | ".join(warnings)
    assert "10 of 25 image cells (40%)" in text and "2 of the 4 image corners" in text
    assert "tilts span only 2 deg" in text and "only 2 views" in text and "9.0 px" in text
    assert refusal.startswith("the model may be 9.0 px wrong at the image corners")
    res.corner_error_px = float("inf")
    assert "diverged" in assess(res)[1]


# --- armsm calibrate camera ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def central_files(central, tmp_path_factory):
    import cv2

    d = tmp_path_factory.mktemp("central")
    for name, img in central:
        cv2.imwrite(str(d / name), img)
    return sorted(d.glob("c*.png"))


def test_cli_refuses_poor_coverage_and_writes_nothing(central_files, tmp_path):
    out = tmp_path / "c6.yaml"
    out.write_text("old\n")
    res = invoke("calibrate", "camera", *central_files, "--board", "9x6", "--square", SQUARE,
                 "-o", out)
    assert res.exit_code == 1
    assert "held out" in res.stdout and "coverage: 9 of 25 image cells" in res.stdout
    err = res.stderr.splitlines()
    assert any(ln.startswith("armsm: warning: only 0 of the 4 image corners") for ln in err)
    assert err[-1].startswith("armsm: error: the boards cover only 36% of the image")
    assert err[-1].endswith(f"nothing written to {out}")
    assert out.read_text() == "old\n" and "wrote" not in res.stdout


def test_cli_force_writes_with_a_warning(central_files, tmp_path):
    from calib.files import load_camera

    out = tmp_path / "c6.yaml"
    res = invoke("calibrate", "camera", *central_files, "--board", "9x6", "--square", SQUARE,
                 "-o", out, "--force")
    assert res.exit_code == 0, res.output
    assert "written anyway (--force)" in res.stderr and f"wrote {out}" in res.stdout
    assert load_camera(out).width == 640


# --- guided capture: armsm record --board --------------------------------------------------
GUIDED = [((170, 130), 420, 30, 45, 5), ((470, 130), 420, 30, 135, -5),
          ((170, 350), 420, 30, -45, 8), ((470, 350), 420, 30, -135, -8),
          ((320, 240), 480, 40, 0, 0), ((320, 110), 440, 35, 90, 3), ((320, 370), 440, 35, -90, -3),
          ((130, 240), 440, 35, 180, 85), ((510, 240), 440, 35, 0, -85)]


@pytest.fixture(scope="module")
def board_recording(tmp_path_factory):
    """A recording of a board shown at nine places, each held still for two frames, with a
    blank frame and a repeat of the first place (nothing new) in between."""
    from hal.camera import Camera, CameraFrame, record

    rng = np.random.default_rng(9)
    imgs = []
    for i, pose in enumerate(GUIDED):
        img = render(CAM, pose, rng=rng)[0]
        imgs += [img, img]
        if i == 2:
            imgs += [np.full_like(img, 110)] + [imgs[0], imgs[0]]

    class Frames(Camera):
        def __init__(self):
            self.i = 0

        def read(self):
            if self.i >= len(imgs):
                return None
            self.i += 1
            return CameraFrame(imgs[self.i - 1], 0.1 * self.i, self.i - 1)

    d = tmp_path_factory.mktemp("moving_board") / "rec"
    record(Frames(), d)
    return d


@pytest.mark.slow
def test_guided_record_keeps_new_still_views_and_names_missing_cells(board_recording,
                                                                     tmp_path):
    import hal
    from calib.intrinsics import coverage_of, find_corners

    out = tmp_path / "views"
    res = invoke("record", "--camera", f"recorded://{board_recording}", "--out", out,
                 "--board", "9x6", "--until-coverage")
    assert res.exit_code == 0, res.output
    kept = [ln for ln in res.stderr.splitlines() if ln.startswith("kept frame")]
    assert kept[0].startswith("kept frame 1: 9 new cells")  # the first place's second frame
    assert "missing (3,0) (4,0)" in kept[0]
    # the blank frame and the repeat of the first place are not kept; the fourth place
    # completes the coverage, and the capture stops there
    assert [ln.split(":")[0] for ln in kept] == [f"kept frame {i}" for i in (1, 3, 5, 10)]
    assert kept[-1].endswith("25 of 25 covered")
    frames = list(hal.open_camera(f"recorded://{out}"))
    assert len(frames) == len(kept) <= len(GUIDED)  # the repeat and the blank are not kept
    views = [find_corners(cv2_gray(f.image), BOARD) for f in frames]
    cov = coverage_of(views, (640, 480))
    assert cov.fraction == 1.0 and "coverage 25 of 25 cells (100%)" in res.stdout
    # the kept views calibrate without a refusal
    res = invoke("calibrate", "camera", *sorted(out.glob("*.png")), "--board", "9x6",
                 "--square", SQUARE, "-o", tmp_path / "cam.yaml")
    assert res.exit_code == 0, res.output


def cv2_gray(img):
    import cv2

    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img


def test_guided_record_needs_a_mode(tmp_path):
    res = invoke("record", "--camera", "recorded://nowhere", "--out", tmp_path / "o",
                 "--board", "9x6")
    assert res.exit_code == 2 and "--until-coverage and/or --every" in res.output
    res = invoke("record", "--camera", "recorded://nowhere", "--out", tmp_path / "o",
                 "--until-coverage")
    assert res.exit_code == 2 and "need --board" in res.output


@pytest.mark.slow
def test_calibrate_camera_captures_live_until_covered(board_recording, tmp_path):
    """``calibrate camera --camera URI``: the guided capture and the calibration in one."""
    out = tmp_path / "cam.yaml"
    res = invoke("calibrate", "camera", "--camera", f"recorded://{board_recording}",
                 "--board", "9x6", "--square", SQUARE, "-o", out)
    assert res.exit_code == 0, res.output
    views = [ln for ln in res.stderr.splitlines() if ln.startswith("view ")]
    assert [ln.split(":")[0] for ln in views] == [f"view {i}" for i in (1, 3, 5, 10)]
    assert "25 of 25" in views[-1] and out.exists()
    assert "coverage: 25 of 25 image cells" in res.stdout


def test_calibrate_camera_takes_images_or_a_camera(tmp_path):
    res = invoke("calibrate", "camera", "--board", "9x6", "--square", 20, "-o", tmp_path / "c")
    assert res.exit_code == 2 and "give chessboard IMAGES or --camera" in res.output
    assert not (tmp_path / "c").exists()
