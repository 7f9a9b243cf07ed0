"""Detector settings on real photos: tags found against each set's reference, the corner error
and the time, for quad_decimate 1 and 2, quad_sigma 0 and 0.8, min_white_black_diff 5 (the
library's default) and 10 (ours).

    python benchmarks/bench_detect_real.py [--data ../shared/realdata] [--passes 3]

The photos are ``shared/realdata`` beside the checkout (see its SOURCES.md; not part of the
repository): ViSP's AprilTag.png (12 tags, reference corners from ViSP's detector), ViSP's
rendered benchmark (5 tags), AprilRobotics' three test photos (47 tags, corners from the C
library at decimate 1 without edge refinement), JuliaRobotics' tagtest.jpg (3 centres),
Duckietown's 26 photos (no per-tag reference: detections counted), amarburg's 80-tag sheet, frontal
(ids) and oblique (counted). A reference tag counts as found when a detection of its id has every
corner within 3 px of it; "err" is the largest corner error of the found ones, px (pixel-centre
convention; the references' C convention converted). Time: the whole set's detection, median of
``--passes`` passes. Prints measured figures only.
"""

from __future__ import annotations

import argparse
import re
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from vision.detect import DetectorConfig, TagDetector  # noqa: E402

C_LIB = 0.5  # the references' pixel centres are at +0.5


def _gray(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise SystemExit(f"bench_detect_real.py: cannot read {path}")
    return image


def _visp_blocks(text: str) -> dict[int, np.ndarray]:
    out: dict[int, list] = {}
    current: list | None = None
    for line in text.splitlines():
        line = line.strip()
        if m := re.match(r"36h11_id:_(\d+)", line):
            current = out.setdefault(int(m.group(1)), [])
        elif line and current is not None:
            current.append([float(v) for v in line.split()])
    return {k: np.array(v) for k, v in out.items()}


def load_sets(root: Path) -> list[tuple[str, list[np.ndarray], list | None]]:
    """(name, grey images, references or None): a reference is (image index, id, 4 x 2 corners
    px) or (image index, id, None, centre) for centre-only ones."""
    visp = root / "lagadic_visp-images" / "AprilTag"
    bench = visp / "benchmark" / "640x480"
    ar = root / "AprilRobotics_apriltag" / "test" / "data"
    julia = root / "JuliaRobotics_AprilTags.jl" / "data"
    duck = root / "duckietown_lib-dt-apriltags" / "test" / "test_files"
    amar = root / "amarburg_apriltags" / "test" / "data"
    sets = []
    refs = [(0, i, rows[:, ::-1] - C_LIB) for i, rows in
            _visp_blocks((visp / "ground_truth_detection.txt").read_text()).items()]
    sets.append(("ViSP photo", [_gray(visp / "AprilTag.png")], refs))
    lines = [ln.split() for ln in (bench / "corners_tag36_11.txt").read_text().splitlines()
             if ln.strip()]
    refs = [(0, int(lines[i][0]), np.array(lines[i + 1:i + 5], dtype=float) - C_LIB)
            for i in range(0, len(lines), 5)]
    sets.append(("ViSP rendered", [_gray(bench / "tag36_11_640x480.png")], refs))
    images, refs = [], []
    for txt in sorted(ar.glob("*.txt")):
        if txt.name.lower() == "readme.txt":
            continue
        images.append(_gray(txt.with_suffix(".jpg")))
        for line in txt.read_text().splitlines():
            nums = [float(v) for v in re.findall(r"-?\d+(?:\.\d+)?", line)]
            if nums:
                refs.append((len(images) - 1, int(nums[0]),
                             np.array(nums[1:9]).reshape(4, 2) - C_LIB))
    sets.append(("AprilRobotics (3)", images, refs))
    centres = np.loadtxt(julia / "tagtest_refpoints_TRANSCRIBED.txt")[:, ::-1] - C_LIB
    ids = (5, 6, 9)  # the transcribed centres are in id order
    sets.append(("Julia", [_gray(julia / "tagtest.jpg")],
                 [(0, i, None, c) for i, c in zip(ids, centres, strict=True)]))
    sets.append(("Duckietown (26)", [_gray(p) for p in sorted(duck.glob("*.png"))], None))
    expected = [int(v) for line in
                (amar / "test_36h11_expected_ids_TRANSCRIBED.txt").read_text().splitlines()
                if not line.startswith("#") for v in line.split()]
    sets.append(("amarburg sheet", [_gray(amar / "test_36h11_greyscale.jpg")],
                 [(0, i, None, None) for i in expected]))
    sets.append(("amarburg oblique", [_gray(amar / "test_36h11_oblique_greyscale.jpg")], None))
    return sets


def score(dets: list[list], refs: list | None) -> tuple[int, float | None]:
    """(found, largest corner or centre error px) of ``refs``; (detections, None) without."""
    if refs is None:
        return sum(len(d) for d in dets), None
    found, worst, used = 0, 0.0, set()
    for k, tag_id, corners, *centre in refs:
        best = None
        for j, d in enumerate(dets[k]):
            if d.id != tag_id or (k, j) in used:
                continue
            if corners is not None:
                err = float(np.abs(d.corners_array() - corners).max())
            elif centre and centre[0] is not None:
                err = float(np.abs(np.asarray(d.center) - centre[0]).max())
            else:
                err = 0.0
            if err < 3.0 and (best is None or err < best[0]):
                best = (err, j)
        if best is not None:
            used.add((k, best[1]))
            found += 1
            worst = max(worst, best[0])
    return found, worst


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / "shared"
                                          / "realdata"))
    ap.add_argument("--passes", type=int, default=3)
    args = ap.parse_args()
    root = Path(args.data)
    if not root.is_dir():
        raise SystemExit(f"bench_detect_real.py: real data not found at {root} (give --data)")
    sets = load_sets(root)
    print("found/reference (largest error px) per set; time: all images of a set, median of "
          f"{args.passes} passes")
    settings = [(dec, sig, wb) for dec in (1.0, 2.0) for sig in (0.0, 0.8) for wb in (5, 10)]
    header = f"{'decimate':>8s} {'sigma':>5s} {'w-b':>3s}  " + "  ".join(
        f"{name:>22s}" for name, _, _ in sets)
    print(header)
    for dec, sig, wb in settings:
        det = TagDetector(DetectorConfig(quad_decimate=dec, quad_sigma=sig,
                                         min_white_black_diff=wb))
        cells = []
        for _name, images, refs in sets:
            times, dets = [], []
            for _ in range(args.passes):
                t0 = time.perf_counter()
                dets = [det.detect(img) for img in images]
                times.append(time.perf_counter() - t0)
            found, err = score(dets, refs)
            ms = statistics.median(times) * 1e3
            text = (f"{found}" if refs is None else
                    f"{found}/{len(refs)} ({err:.2f})" if err is not None else f"{found}")
            cells.append(f"{text} {ms:5.0f} ms")
        print(f"{dec:8.1f} {sig:5.1f} {wb:3d}  " + "  ".join(f"{c:>22s}" for c in cells),
              flush=True)


if __name__ == "__main__":
    main()
