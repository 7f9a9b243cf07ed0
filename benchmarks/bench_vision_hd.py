"""Vision step figures at HD: 1280 x 720 and 1920 x 1080 rendered frames with 1, 5, 20 and 50
moving tags; fps of ``VisionStep`` with ROI tracking off, on, and with the candidate search,
detections lost against the full-frame detector, corner error against the renderer's truth, and
the per-tag cost outside detection.

    python benchmarks/bench_vision_hd.py [--frames 20] [--runs 2] [--noise 1.5]
                                         [--sizes 1280x720,1920x1080] [--tags 1,5,20,50]
                                         [--threads 1] [--variants off,roi,mask,cand,sigma]

Frames are rendered once up front (``vision.render``, supersample 1, image noise ``--noise`` grey
levels, a 16-bit depth image with 1 % holes); only the ``VisionStep.step`` calls are timed. The
variants are interleaved per frame in a rotating order, so load changes hit them alike; each run
starts fresh steps over the same frames. Camera 600 mm above the table with the field of view of
bench_vision.py (f = 0.9375 * width px: 2.0 px/mm at 1280 wide, 3.0 at 1920); 20 mm tags (40 /
60 px) on a grid, each on its own 15 mm circle at 60 mm/s (phase by id), turning 20 deg/s.

Variants: ``off`` = ROI tracking off (every frame a full pass; its detections are the reference
"full-frame detection"); ``roi`` = the defaults (ROI tracking, crop method); ``mask`` = ROI on with
the mask method (bit-identical to full frames); ``cand`` = ROI on with
``DetectorConfig(candidates="aruco")`` (full passes search around OpenCV's candidate quads);
``sigma`` = ROI on with ``quad_sigma=0.8`` (quads found on a blurred image, edges refined on the
original); ``cand_off``, ``sigma_off``: the same with ROI off; ``off_t2``, ``roi_t2``, ``sigma_t2``:
``off``, ``roi``, ``sigma`` with 2 detector threads. Prints measured figures only: fps
as p50 of a run, ``lo-hi`` across runs.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from vision.detect import DetectorConfig  # noqa: E402
from vision.pipeline import VisionConfig, VisionStep  # noqa: E402
from vision.render import Effects, PinholeCamera, Scene, Tag, overhead_pose, render  # noqa: E402

HEIGHT_MM, FPS, TAG_MM = 600.0, 30.0, 20.0
SIGMA = 0.8  # px, quad_sigma of the "sigma" variants


def camera_for(width: int, height: int) -> PinholeCamera:
    """Straight down from 600 mm, f = 0.9375 * width px (the 640 x 480 benchmark's view)."""
    f = width * 600.0 / 640.0
    return PinholeCamera(f, f, (width - 1) / 2, (height - 1) / 2, width, height).with_pose(
        *overhead_pose((0, 0, 0), HEIGHT_MM))


def grid_scene(n_tags: int, t: float) -> Scene:
    """``n_tags`` 20 mm tags on a grid filling the 640 x 360 mm view (world y across the image,
    x up it), each on a 15 mm circle at 60 mm/s (phase by id), turning 20 deg/s."""
    cols = max(1, math.ceil(math.sqrt(n_tags * 16 / 9)))
    rows = math.ceil(n_tags / cols)
    w = 60.0 / 15.0  # rad/s on a 15 mm circle at 60 mm/s
    tags = []
    for i in range(n_tags):
        r, c = divmod(i, cols)
        y = (c + 0.5) / cols * 520.0 - 260.0
        x = (r + 0.5) / rows * 260.0 - 130.0
        ph = 0.7 * i
        tags.append(Tag(i, x + 15 * math.cos(w * t + ph), y + 15 * math.sin(w * t + ph),
                        (37 * i + 20 * t) % 360, TAG_MM))
    return Scene(tags=tags)


def render_frames(size: tuple[int, int], n_tags: int, n: int, noise: float, seed: int) -> list:
    """(BGR image, t s, depth uint16 mm, {id: 4 x 2 truth corners px}) for ``n`` frames."""
    cam = camera_for(*size)
    rng = np.random.default_rng(seed)
    eff = Effects(noise_sigma=noise, depth_holes=0.01)
    out = []
    for i in range(n):
        img, truth, depth = render(grid_scene(n_tags, i / FPS), cam, eff, supersample=1,
                                   rng=rng, depth=True)
        corners = {g["id"]: np.array(g["corners"]) for g in truth["tags"] if g["visible"]}
        out.append((img, i / FPS, depth, corners))
    return out


VARIANTS = ("off", "roi", "mask", "cand", "sigma", "cand_off", "sigma_off", "off_t2", "roi_t2",
            "sigma_t2")


def variant_config(name: str, threads: int) -> VisionConfig:
    """The ``VisionConfig`` of variant ``name`` (module doc) with ``threads`` detector threads."""
    if name.endswith("_t2"):
        name, threads = name[:-3], 2
    det = DetectorConfig(threads=threads)
    if name.startswith("cand"):
        det = replace(det, candidates="aruco")
    if name.startswith("sigma"):
        det = replace(det, quad_sigma=SIGMA)
    if name == "mask":
        return VisionConfig(detector=det, roi_method="mask")
    return VisionConfig(detector=det, roi_tracking=not name.endswith("off"))


def measure(frames: list, configs: dict[str, VisionConfig], runs: int) -> dict:
    """Per variant: p50 fps of each run, per-tag ms outside detection (median per frame),
    ROI frames, and on the first run detections lost/extra vs ``off`` on the same frame, largest
    corner difference vs ``off`` and corner errors vs the truth (px)."""
    names = list(configs)
    res = {k: {"fps": [], "secs": [], "nondet": [], "roi": 0, "lost": 0, "extra": 0,
               "d_off": 0.0, "err": []} for k in names}
    ref = 0
    for run in range(runs):
        steps = {k: VisionStep(c, timer=time.perf_counter) for k, c in configs.items()}
        secs = {k: [] for k in names}
        for i, (img, t, depth, truth) in enumerate(frames):
            out = {}
            for k in names[i % len(names):] + names[:i % len(names)]:
                t0 = time.perf_counter()
                out[k] = steps[k].step(img, t, depth)
                dt = time.perf_counter() - t0
                secs[k].append(dt)
                n = len(out[k].detections)
                if n:
                    res[k]["nondet"].append((dt - out[k].diagnostics.detect_s) / n)
            if run:
                continue
            want = {d.id: d for d in out["off"].detections} if "off" in out else None
            ref += len(want or ())
            for k in names:
                r = res[k]
                r["roi"] += not out[k].diagnostics.full_frame
                got = {d.id: d for d in out[k].detections}
                for j, d in got.items():
                    if j in truth:
                        r["err"].append(float(np.abs(d.corners_array() - truth[j]).max()))
                if want is None:
                    continue
                r["lost"] += len(want.keys() - got.keys())
                r["extra"] += len(got.keys() - want.keys())
                for j in want.keys() & got.keys():
                    diff = np.abs(want[j].corners_array() - got[j].corners_array()).max()
                    r["d_off"] = max(r["d_off"], float(diff))
        for k in names:
            res[k]["fps"].append(1.0 / statistics.median(secs[k]))
            res[k]["secs"].extend(secs[k])
    return {"res": res, "ref": ref, "n": len(frames)}


def _rng(values: list[float], fmt: str = "{:.1f}") -> str:
    lo, hi = min(values), max(values)
    return fmt.format(lo) if fmt.format(lo) == fmt.format(hi) else \
        f"{fmt.format(lo)}-{fmt.format(hi)}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20, help="frames per sequence")
    ap.add_argument("--runs", type=int, default=2, help="timed runs over each sequence")
    ap.add_argument("--noise", type=float, default=1.5, help="image noise sigma, grey levels")
    ap.add_argument("--sizes", default="1280x720,1920x1080")
    ap.add_argument("--tags", default="1,5,20,50", help="tag counts")
    ap.add_argument("--threads", type=int, default=1, help="detector threads")
    ap.add_argument("--variants", default="off,roi,mask,cand,sigma")
    args = ap.parse_args()
    sizes = [tuple(int(v) for v in s.lower().split("x")) for s in args.sizes.split(",")]
    counts = [int(v) for v in args.tags.split(",")]
    chosen = [v.strip() for v in args.variants.split(",") if v.strip()]
    bad = [v for v in chosen if v not in VARIANTS]
    if bad or not chosen or args.frames < 1 or args.runs < 1:
        raise SystemExit(f"bench_vision_hd.py: bad arguments (variants: {', '.join(VARIANTS)})")
    configs = {k: variant_config(k, args.threads) for k in chosen}
    print(f"noise {args.noise:g} grey levels, {args.frames} frames per sequence, {args.runs} runs; "
          f"detector {configs[chosen[0]].detector}")
    t0 = time.perf_counter()
    seqs = {(s, n): render_frames(s, n, args.frames, args.noise, 100 * n + s[0])
            for s in sizes for n in counts}
    print(f"rendered in {time.perf_counter() - t0:.0f} s\n")
    print("fps: p50 of a run, lo-hi across runs; per-tag: median ms per detected tag of the step "
          "outside grey conversion + detection;\nlost/extra: detections vs the ROI-off step on the "
          "same frame (first run); |d| px: largest corner difference from it;\n"
          "corner err px vs the renderer's truth: median / max over detections (first run); "
          "ROI: frames searched in "
          "windows")
    print(f"{'size':9s} {'tags':>4s} {'variant':8s} {'fps':>11s} {'ms p50':>7s} {'per-tag':>7s} "
          f"{'ROI':>6s} {'lost':>5s} {'extra':>5s} {'|d| px':>7s} {'err med/max':>12s}")
    for (size, n), frames in seqs.items():
        m = measure(frames, configs, args.runs)
        for k, r in m["res"].items():
            per_tag = statistics.median(r["nondet"]) * 1e3 if r["nondet"] else float("nan")
            err = (f"{statistics.median(r['err']):.3f}/{max(r['err']):.3f}" if r["err"]
                   else "-")
            print(f"{size[0]}x{size[1]:<4d} {n:4d} {k:8s} {_rng(r['fps']):>11s} "
                  f"{statistics.median(r['secs']) * 1e3:7.1f} {per_tag:7.3f} "
                  f"{r['roi']:3d}/{m['n']:<2d} {r['lost']:5d} {r['extra']:5d} "
                  f"{r['d_off']:7.1e} {err:>12s}")
        print(f"{'':9s} {'':4s} (full-frame detections, first run: {m['ref']})")


if __name__ == "__main__":
    main()
