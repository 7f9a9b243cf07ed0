"""Vision step figures at 640 x 480 on rendered frames: cost of the raw full-frame detector vs the
whole ``VisionStep`` (detect + track + depth) with ROI tracking off and on (both ROI methods),
detections lost by the ROI search, and centre jitter of static tags, filtered vs raw.

    python benchmarks/bench_vision.py [--frames 150] [--noise 1.5] [--reps 2]

Frames are rendered once up front (``vision.render``, supersample 1, image noise ``--noise`` grey
levels, a 16-bit depth image with 1 % holes); only the vision calls are timed, interleaved per
frame in a rotating order so that load changes hit them alike. Camera f = 600 px, 360 mm above
the table (1.67 px/mm: 60 mm/s = 100 px/s); tags 30 mm (50 px). Prints measured figures only.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from vision.detect import DetectorConfig, TagDetector  # noqa: E402
from vision.pipeline import VisionConfig, VisionStep  # noqa: E402
from vision.render import Effects, PinholeCamera, Scene, Tag, overhead_pose, render  # noqa: E402

W, H, F, HEIGHT_MM, FPS = 640, 480, 600.0, 360.0, 30.0
CAMERA = PinholeCamera(F, F, (W - 1) / 2, (H - 1) / 2, W, H).with_pose(
    *overhead_pose((0, 0, 0), HEIGHT_MM))


def _triangle(t: float, lo: float, hi: float, speed: float) -> float:
    """Back and forth between lo and hi (mm) at ``speed`` mm/s, starting at lo."""
    span = hi - lo
    s = (t * speed) % (2 * span)
    return lo + (s if s < span else 2 * span - s)


def tracking_scene(n_tags: int, t: float) -> Scene:
    """1-3 moving 30 mm tags: A on a 45 mm circle at 60 mm/s (turning 20 deg/s), B back and
    forth along x at 60 mm/s (reversing every 3 s), C back and forth along y at 30 mm/s."""
    w = 60.0 / 45.0
    tags = [Tag(1, 40 + 45 * math.cos(w * t), 90 + 45 * math.sin(w * t), 20 * t, 30),
            Tag(2, _triangle(t, -90, 90, 60), -100, 30, 30),
            Tag(3, -70, _triangle(t + 1.3, -40, 40, 30), -15 - 10 * t, 30)]
    return Scene(tags=tags[:n_tags])


def static_scene(t: float) -> Scene:
    return Scene(tags=[Tag(0, 70, 100, 10, 30), Tag(4, 70, -100, 60, 30),
                       Tag(5, -70, 100, -30, 30), Tag(6, -70, -100, 0, 30)])


def render_frames(scene_at, n: int, noise: float, seed: int) -> list[tuple]:
    rng = np.random.default_rng(seed)
    eff = Effects(noise_sigma=noise, depth_holes=0.01)
    out = []
    for i in range(n):
        img, _, depth = render(scene_at(i / FPS), CAMERA, eff, supersample=1, rng=rng, depth=True)
        out.append((img, i / FPS, depth))
    return out


def compare(frames: list[tuple], reps: int) -> dict:
    """Per-frame seconds of: the raw detector, the step with ROI off, with ROI on (crop and mask
    methods); the calls on one frame run in a rotating order. On the first pass also counts the
    ROI steps' detections lost/extra against the raw full-frame detector on the same frames and
    their largest centre and corner differences (px)."""
    detector = TagDetector(DetectorConfig())
    names = ("raw", "off", "crop", "mask")
    secs: dict[str, list[float]] = {k: [] for k in names}
    overhead: list[float] = []  # step (ROI off) minus its grey conversion + detection, s
    stats = {k: {"lost": 0, "extra": 0, "dc": 0.0, "dk": 0.0, "roi": 0} for k in ("mask", "crop")}
    found = 0
    for rep in range(reps):
        steps = {"off": VisionStep(VisionConfig(roi_tracking=False), timer=time.perf_counter),
                 "crop": VisionStep(VisionConfig(roi_method="crop")),
                 "mask": VisionStep(VisionConfig(roi_method="mask"))}
        for i, (img, t, depth) in enumerate(frames):
            out = {}
            for k in names[i % 4:] + names[:i % 4]:
                t0 = time.perf_counter()
                out[k] = detector.detect(img) if k == "raw" else steps[k].step(img, t, depth)
                secs[k].append(time.perf_counter() - t0)
                if k == "off":
                    overhead.append(secs[k][-1] - out[k].diagnostics.detect_s)
            if rep:
                continue
            want = {d.id: d for d in out["raw"]}
            found += len(want)
            for k, st in stats.items():
                res = out[k]
                st["roi"] += not res.diagnostics.full_frame
                got = {d.id: d for d in res.detections}
                st["lost"] += len(want.keys() - got.keys())
                st["extra"] += len(got.keys() - want.keys())
                for j in want.keys() & got.keys():
                    a, b = want[j], got[j]
                    st["dc"] = max(st["dc"], float(np.abs(np.subtract(a.center, b.center)).max()))
                    st["dk"] = max(st["dk"], float(np.abs(a.corners_array()
                                                          - b.corners_array()).max()))
    return {"secs": secs, "stats": stats, "found": found, "n": len(frames), "overhead": overhead}


def jitter(frames: list[tuple], warm: int) -> tuple[list[float], float]:
    """Per-tag raw/filtered centre std ratio (std over frames >= warm, both axes pooled) and
    the pooled figure 1 / sqrt(mean(var_filtered / var_raw)) over tags and axes."""
    step = VisionStep()
    raw: dict[int, list] = {}
    fil: dict[int, list] = {}
    for i, (img, t, depth) in enumerate(frames):
        res = step.step(img, t, depth)
        if i < warm:
            continue
        for d in res.detections:
            raw.setdefault(d.id, []).append(d.center)
        for tr in res.tracks:
            fil.setdefault(tr.tag_id, []).append(tr.center)
    per_tag, var_ratios = [], []
    for k in sorted(raw):
        r, f = np.array(raw[k]), np.array(fil[k])
        if r.std(axis=0).max() < 1e-9:  # no image noise: nothing to smooth
            return [], float("nan")
        per_tag.append(math.sqrt(r.var(axis=0).sum() / f.var(axis=0).sum()))
        var_ratios.extend(f.var(axis=0) / r.var(axis=0))
    return per_tag, 1.0 / math.sqrt(float(np.mean(var_ratios)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=150, help="frames per tracking sequence")
    ap.add_argument("--noise", type=float, default=1.5, help="image noise sigma, grey levels")
    ap.add_argument("--reps", type=int, default=2, help="timed passes over each sequence")
    args = ap.parse_args()
    settings = DetectorConfig()
    print(f"640x480, noise {args.noise:g} grey levels, {args.frames} frames per sequence, "
          f"{args.reps} timed passes; detector {settings}")
    cfg = VisionConfig()
    print(f"VisionConfig defaults: full_frame_every={cfg.full_frame_every}, "
          f"roi_margin_px={cfg.roi_margin_px:g}, roi_margin_sigma={cfg.roi_margin_sigma:g}, "
          f"roi_method={cfg.roi_method}; tracker {cfg.tracker}")
    t0 = time.perf_counter()
    seqs = {n: render_frames(lambda t, n=n: tracking_scene(n, t), args.frames, args.noise, n)
            for n in (1, 2, 3)}
    still = render_frames(static_scene, 2 * args.frames, args.noise, 9)
    print(f"rendered in {time.perf_counter() - t0:.1f} s\n")

    print("per-frame cost, ms: median (mean); ratio = mean / mean of the raw full-frame detector;")
    print("non-det = median ms of the ROI-off step outside grey conversion + detection")
    print(f"{'sequence':9s} {'raw detect':>15s} {'ROI off':>15s} {'ratio':>5s} {'non-det':>7s} "
          f"{'ROI mask':>15s} {'ratio':>5s} {'ROI crop':>15s} {'ratio':>5s}")
    results = []
    for name, frames in [(f"{n} moving", seqs[n]) for n in (1, 2, 3)] + [("4 static", still)]:
        c = compare(frames, args.reps)
        results.append((name, c))
        med = {k: statistics.median(v) * 1e3 for k, v in c["secs"].items()}
        mean = {k: statistics.fmean(v) * 1e3 for k, v in c["secs"].items()}
        cells = [f"{med[k]:6.2f} ({mean[k]:6.2f})" for k in ("raw", "off", "mask", "crop")]
        ratios = [mean[k] / mean["raw"] for k in ("off", "mask", "crop")]
        extra_ms = statistics.median(c["overhead"]) * 1e3
        print(f"{name:9s} {cells[0]:>15s} {cells[1]:>15s} {ratios[0]:5.3f} {extra_ms:7.2f} "
              f"{cells[2]:>15s} {ratios[1]:5.3f} {cells[3]:>15s} {ratios[2]:5.3f}")
    print("\nROI steps vs the raw full-frame detector on the same frames (first pass)")
    print(f"{'sequence':9s} {'full dets':>9s} {'method':>6s} {'ROI frames':>10s} {'lost':>5s} "
          f"{'extra':>5s} {'max |dc| px':>11s} {'max |dcorner| px':>16s}")
    for name, c in results:
        for k, st in c["stats"].items():
            print(f"{name:9s} {c['found']:9d} {k:>6s} {st['roi']:4d}/{c['n']:<5d} "
                  f"{st['lost']:5d} {st['extra']:5d} {st['dc']:11.1e} {st['dk']:16.1e}")
    per_tag, pooled = jitter(still, warm=int(FPS))
    if not per_tag:
        print("\nstatic-tag centre jitter: none (no image noise)")
        return
    print(f"\nstatic-tag centre jitter, raw/filtered std over {len(still) - int(FPS)} frames "
          f"after 1 s: per tag {', '.join(f'{r:.2f}' for r in per_tag)}; pooled {pooled:.2f}")


if __name__ == "__main__":
    main()
