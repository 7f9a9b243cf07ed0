"""``armsm calibrate table`` and ``armsm locate`` end to end on the rendered table fixture."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import hal
from calib.files import CameraModel, save_camera
from calib.table import load_table
from tests.helpers import invoke as run

FIX = Path(__file__).resolve().parents[1] / "fixtures" / "recorded"
IMAGE = str(FIX / "table" / "000000.jpg")


@pytest.fixture(scope="module")
def truth():
    return hal.open_camera(f"recorded://{FIX / 'table'}").read().truth


@pytest.fixture
def camera_file(tmp_path, truth):
    c = truth["camera"]
    k = np.array([[c["fx"], 0, c["cx"]], [0, c["fy"], c["cy"]], [0, 0, 1.0]])
    path = tmp_path / "camera.yaml"
    save_camera(path, CameraModel(k, np.asarray(c["dist"]), c["width"], c["height"]))
    return path


@pytest.mark.parametrize("method", ["projective", "seed"])
def test_calibrate_then_locate(tmp_path, camera_file, truth, method):
    out = tmp_path / "table.yaml"
    extra = ["--camera", camera_file] if method == "projective" else []
    r = run("calibrate", "table", IMAGE, "--layout", "seed", "--method", method, *extra,
            "-o", out)
    assert r.exit_code == 0, r.output
    assert "residual rms" in r.output and load_table(out).method == method
    height = ["--height", 15] if method == "projective" else []  # the seed maps z = 0 only
    r = run("locate", IMAGE, "--table", out, *height, "--json")
    assert r.exit_code == 0, r.output
    found = json.loads(r.output)
    tags = {o["id"]: o for o in found if o["kind"] == "tag"}
    assert set(tags) == {0, 1, 2, 3, 4}
    for t in truth["tags"]:
        assert math.hypot(tags[t["id"]]["x_mm"] - t["world"][0],
                          tags[t["id"]]["y_mm"] - t["world"][1]) < 0.5
    bricks = {o["color"]: o for o in found if o["kind"] == "brick"}
    assert set(bricks) == {"red", "white", "black"}
    if method == "projective":  # bricks' tops at 15 mm need the camera pose
        for b in truth["bricks"]:
            got = bricks[b["color"]]
            assert math.hypot(got["x_mm"] - b["world"][0], got["y_mm"] - b["world"][1]) < 1.5
            assert abs((got["yaw_deg"] - b["yaw_deg"] + 90) % 180 - 90) < 2.0


def test_locate_a_recorded_sequence_smooths_tags(tmp_path, camera_file):
    out = tmp_path / "table.yaml"
    assert run("calibrate", "table", IMAGE, "--layout", "seed", "--camera", camera_file,
               "-o", out).exit_code == 0
    r = run("locate", f"recorded://{FIX / 'table'}", "--table", out, "--no-bricks", "--json")
    assert r.exit_code == 0, r.output
    assert sorted(o["id"] for o in json.loads(r.output)) == [0, 1, 2, 3, 4]


def test_seed_method_refuses_a_height(tmp_path):
    out = tmp_path / "seed.yaml"
    assert run("calibrate", "table", IMAGE, "--layout", "seed", "--method", "seed",
               "-o", out).exit_code == 0
    r = run("locate", IMAGE, "--table", out, "--height", 15)
    assert r.exit_code == 1 and "table plane only" in r.output


def test_failed_calibration_writes_nothing_and_names_the_tags(tmp_path):
    out = tmp_path / "table.yaml"
    out.write_text("previous: file\n")
    r = run("calibrate", "table", str(FIX / "moving_tag" / "000000.jpg"), "--layout", "seed",
            "-o", out)
    assert r.exit_code == 1
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and "layout tag(s) 0, 1, 2, 3, 4 not visible" in lines[0]
    assert out.read_text() == "previous: file\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["table.yaml"]


def test_locate_refuses_another_image_size(tmp_path, camera_file):
    import cv2

    out = tmp_path / "table.yaml"
    assert run("calibrate", "table", IMAGE, "--layout", "seed", "--camera", camera_file,
               "-o", out).exit_code == 0
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), cv2.resize(cv2.imread(IMAGE), (320, 240)))
    r = run("locate", small, "--table", out)
    assert r.exit_code == 1 and "320x240" in r.output and "640x480" in r.output


def test_bad_table_file_is_one_line(tmp_path):
    bad = tmp_path / "t.yaml"
    bad.write_text("armsm_table_version: 99\n")
    r = run("locate", IMAGE, "--table", bad)
    assert r.exit_code == 1 and r.output.count("\n") == 1 and "version 99" in r.output


def test_detect_and_locate_draw_what_they_found(tmp_path, camera_file):
    import cv2

    plain = cv2.imread(IMAGE)
    pic = tmp_path / "tags.png"
    r = run("detect", IMAGE, "--overlay", pic)
    assert r.exit_code == 0, r.output
    drawn = cv2.imread(str(pic))
    assert drawn.shape == plain.shape and np.mean(drawn != plain) > 0.001
    green = (drawn[:, :, 1] > 180) & (drawn[:, :, 0] < 60) & (drawn[:, :, 2] < 60)
    assert green.sum() > 200  # five tag outlines
    table = tmp_path / "table.yaml"
    assert run("calibrate", "table", IMAGE, "--layout", "seed", "--camera", camera_file,
               "-o", table).exit_code == 0
    located = tmp_path / "located.png"
    r = run("locate", IMAGE, "--table", table, "--height", 15, "--overlay", located)
    assert r.exit_code == 0, r.output
    assert np.mean(cv2.imread(str(located)) != drawn) > 0.001  # rings and mm labels on top


@pytest.mark.parametrize("args, message", [
    (["detect", IMAGE, IMAGE, "--overlay", "x.png"], "one IMAGE"),
    (["detect", IMAGE, "--overlay", "x.gif"], "must end in .png or .jpg"),
    (["detect", IMAGE, "--overlay", IMAGE], "refusing to overwrite it"),
])
def test_overlay_refusals(args, message, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = run(*args)
    assert r.exit_code == 2 and message in r.output, r.output
