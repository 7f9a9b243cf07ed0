"""``armsm print``: tag sheets and chessboards at exact scale, read back and measured.

The PNGs are detected with the project's detector (tags) and OpenCV's chessboard finder; a tag's
black square must be ``size_mm * dpi / 25.4`` px within 1 px (edges are rounded to whole pixels:
within half a pixel each), the board's corner spacing likewise, the scale bar 100 mm. SVG and PDF
are checked structurally (page size in mm / points, the same rectangles).
"""

from __future__ import annotations

import re
import struct
import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pytest

from tests.helpers import invoke
from vision.sheets import Rect, tag_sheet, to_svg

MM = 25.4


def png_dpi(data: bytes) -> float:
    i = data.index(b"pHYs")
    ppm_x, ppm_y, unit = struct.unpack(">IIB", data[i + 4:i + 13])
    assert unit == 1 and ppm_x == ppm_y
    return ppm_x * 0.0254


@pytest.mark.parametrize(("ids", "size", "dpi"), [("0-9", 40, 200), ("3,17,586", 25, 300)])
def test_tag_sheet_png_detects_at_its_printed_size(tmp_path, ids, size, dpi):
    from vision.detect import TagDetector

    out = tmp_path / "tags.png"
    res = invoke("print", "tags", ids, "--size", size, "--dpi", dpi, "-o", out)
    assert res.exit_code == 0, res.output
    assert f"{size * dpi / MM:.1f} px at {dpi} dpi" in res.output
    data = out.read_bytes()
    assert png_dpi(data) == pytest.approx(dpi, abs=0.01)
    img = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    assert img.shape == (round(297 * dpi / MM), round(210 * dpi / MM))
    dets = TagDetector().detect(img)
    want = [int(v) for v in re.findall(r"\d+", ids)]
    want = list(range(want[0], want[1] + 1)) if "-" in ids else want
    assert sorted(d.id for d in dets) == sorted(want)
    edge = size * dpi / MM
    for d in dets:
        c = np.asarray(d.corners, float)
        sides = np.linalg.norm(c - np.roll(c, 1, axis=0), axis=1)
        assert np.abs(sides - edge).max() < 1.0, (d.id, sides, edge)


def test_scale_bar_is_100_mm(tmp_path):
    dpi = 200
    sheet = tag_sheet([0, 1], 30)
    x, y, length = sheet.marks["scale bar"]
    assert length == 100
    out = tmp_path / "t.png"
    assert invoke("print", "tags", "--ids", "0,1", "--size", 30, "--dpi", dpi,
                  "-o", out).exit_code == 0
    img = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    row = img[round((y + 0.25) * dpi / MM)]  # through the bar (0.5 mm thick)
    black = np.flatnonzero(row < 128)
    run = black[black >= round(x * dpi / MM) - 2]
    run = run[: np.argmax(np.diff(np.r_[run, run[-1] + 99]) > 1) + 1]  # the first black run
    assert abs(len(run) - 100 * dpi / MM) <= 1.0


def test_board_png_is_found_with_the_right_pattern_and_spacing(tmp_path):
    dpi = 100
    out = tmp_path / "board.png"
    res = invoke("print", "board", "--board", "9x6", "--square-mm", 25, "--dpi", dpi, "-o", out)
    assert res.exit_code == 0, res.output
    img = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    assert img.shape == (round(210 * dpi / MM), round(297 * dpi / MM))  # landscape A4
    ok, corners = cv2.findChessboardCorners(img, (9, 6))
    assert ok
    grid = corners.reshape(6, 9, 2)
    step = 25 * dpi / MM
    assert np.abs(np.linalg.norm(np.diff(grid, axis=1), axis=2) - step).max() < 1.0
    assert np.abs(np.linalg.norm(np.diff(grid, axis=0), axis=2) - step).max() < 1.0


def test_svg_is_in_mm_with_the_same_rectangles(tmp_path):
    sheet = tag_sheet([0, 5], 40)
    out = tmp_path / "tags.svg"
    assert invoke("print", "tags", "0,5", "--size", 40, "-o", out).exit_code == 0
    assert out.read_text() == to_svg(sheet)
    root = ET.fromstring(out.read_text())
    assert (root.get("width"), root.get("height"), root.get("viewBox")) == (
        "210mm", "297mm", "0 0 210 297")
    ns = "{http://www.w3.org/2000/svg}"
    rects = [r for r in root.iter(f"{ns}rect") if r.get("fill") is None]
    assert len(rects) == sum(isinstance(i, Rect) for i in sheet.items)
    x0, y0, edge = sheet.marks["tag 5"]
    inside = [r for r in rects if x0 - 1e-3 <= float(r.get("x")) < x0 + edge
              and y0 - 1e-3 <= float(r.get("y")) < y0 + edge]
    right = max(float(r.get("x")) + float(r.get("width")) for r in inside)
    bottom = max(float(r.get("y")) + float(r.get("height")) for r in inside)
    assert right - x0 == pytest.approx(40, abs=1e-3) and bottom - y0 == pytest.approx(40, abs=1e-3)
    assert any("id 5  40 mm" in (t.text or "") for t in root.iter(f"{ns}text"))


@pytest.mark.parametrize(("args", "code", "message"), [
    (["tags", "0-99", "--size", "40", "-o", "t.png"], 1, "do not fit on one a4 page (at most"),
    (["tags", "0-3", "--size", "40", "-o", "t.jpg"], 2, "must end in .png, .svg, .pdf"),
    (["tags", "5-2", "--size", "40", "-o", "t.png"], 2, "runs backwards"),
    (["tags", "1,x", "--size", "40", "-o", "t.png"], 2, "is not like 0-9,12"),
    (["tags", "600", "--size", "40", "-o", "t.png"], 1, "ids are 0..586, not 600"),
    (["tags", "1", "--ids", "2", "--size", "40", "-o", "t.png"], 2, "give the tag ids once"),
    (["tags", "1", "--size", "nan", "-o", "t.png"], 2, "positive, finite"),
    (["board", "--board", "9x6", "--square", "40", "-o", "b.png"], 1,
     "does not fit on a4 paper; at most 26.2 mm squares"),
    (["board", "--board", "9by6", "--square", "20", "-o", "b.png"], 1, "is not like 9x6"),
])
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, monkeypatch, args, code, message):
    monkeypatch.chdir(tmp_path)
    res = invoke("print", *args)
    assert res.exit_code == code, res.output
    lines = [ln for ln in res.output.splitlines() if ln.startswith("armsm: ")]
    assert len(lines) == 1 and message in lines[0], res.output
    assert list(tmp_path.iterdir()) == []


def test_pdf_page_is_the_paper_at_exact_size(tmp_path):
    pytest.importorskip("PIL")
    out = tmp_path / "board.pdf"
    r = invoke("print", "board", "--board", "7x5", "--square", 20, "--dpi", 100, "-o", out)
    assert r.exit_code == 0, r.output
    data = out.read_bytes()
    assert data.startswith(b"%PDF-")
    m = re.search(rb"/MediaBox \[\s*0 0 ([\d.]+) ([\d.]+)\s*\]", data)
    assert m, data[:400]
    assert float(m.group(1)) == pytest.approx(210 / MM * 72, abs=0.5)  # A4 portrait, points
    assert float(m.group(2)) == pytest.approx(297 / MM * 72, abs=0.5)
    # the page's picture is the sheet's raster at --dpi (100 px per inch)
    w = re.search(rb"/Width (\d+)", data)
    h = re.search(rb"/Height (\d+)", data)
    assert (int(w.group(1)), int(h.group(1))) == (round(210 / MM * 100), round(297 / MM * 100))
