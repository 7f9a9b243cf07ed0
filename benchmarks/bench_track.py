"""Track-and-grasp decision benchmark (closed loop on ``hal.simtrack``, 30 fps):

1. time from the tag block coming to rest to the grasp decision (target <= 0.5 s);
2. false grasp decisions while the block moves slowly (2-8 mm/s, random direction; target 0 in
   100 runs), while the arm follows it;
3. machine overhead per frame (``step`` time minus the vision step's time).

Each of 1 and 2 for this machine (Kalman track stationary + centring + arm-frame stillness over
``settle_s``) and for the seed's rule (N consecutive frames with the raw detection within the
tolerance: the seed document's 50 frames / 2 px, and the public code's 10 frames / 10 px).

For speed, 1 and 2 use *projected* vision: the tag's corners projected through the wrist camera
(exact pose from FK) plus Gaussian corner noise (0.15 px), fed to the real Kalman tracker, and
the depth of the tag centre (1 mm rounding). ``--render`` runs 1 with the real renderer and
detector instead (slower). Run: ``.venv/bin/python benchmarks/bench_track.py [--runs 100]``.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import argparse  # noqa: E402
import math  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from armsm.track import TrackAndGrasp, sim_config  # noqa: E402
from hal.simtrack import Block, TrackWorld  # noqa: E402
from vision.depth import DepthReading  # noqa: E402
from vision.detect import TagDetection  # noqa: E402
from vision.pipeline import TrackedTag  # noqa: E402
from vision.render import tag_corners_world  # noqa: E402
from vision.tracks import TagTracker  # noqa: E402


class _Result:
    def __init__(self, t, detections, tracks):
        self.timestamp, self.detections, self.tracks = t, tuple(detections), tuple(tracks)


class ProjectedVision:
    """``VisionStep`` stand-in: projected corners + noise -> the real ``TagTracker``."""

    def __init__(self, config, world: TrackWorld, sigma_px: float = 0.15, seed: int = 0):
        self.config, self.world, self.sigma = config, world, sigma_px
        self.rng = np.random.default_rng(seed)
        self.reset()

    def reset(self):
        self.tracker = TagTracker(self.config.tracker)

    def step(self, image, t, depth=None):
        f = self._frame
        dets, depth_mm = [], None
        for tag in f._scene.tags:
            cw = tag_corners_world(tag, f._scene.table_z_mm)
            uv = f._camera.project(cw)
            if not np.all(np.isfinite(uv)):
                continue
            uv = uv + self.rng.normal(0.0, self.sigma, uv.shape)
            if np.any(uv < 0) or np.any(uv[:, 0] > 639) or np.any(uv[:, 1] > 479):
                continue
            c = uv.mean(axis=0)
            d01 = uv[1] - uv[0]
            dets.append(TagDetection(tag.id, "tag36h11", (float(c[0]), float(c[1])),
                                     tuple((float(a), float(b)) for a, b in uv), 80.0, 0, t,
                                     math.degrees(math.atan2(d01[1], d01[0]))))
            ctr = np.array([[tag.x_mm, tag.y_mm, tag.z_mm]])
            depth_mm = float(round(f._camera.to_camera(ctr)[0, 2]))
        tracks = self.tracker.update(dets, t)
        out = [TrackedTag.of(tr, DepthReading(depth_mm, depth_mm is not None, 1, 9)
                             if depth_mm else DepthReading(None, False, 15, 0))
               for tr in tracks]
        return _Result(t, dets, out)


class CountingRule(TrackAndGrasp):
    """The seed's rule: N consecutive frames with the raw detection centre within ``tol`` px of
    the image centre, then grasp (depth and distance gates as in this machine)."""

    def __init__(self, *a, frames: int = 50, tol: float = 2.0, **kw):
        super().__init__(*a, **kw)
        self.n_frames, self.tol, self.count = frames, tol, 0

    def step_tracking(self):
        if not self._see() or self._lost() or self.track is None:
            return
        self._servo()
        det = next((d for d in self.result.detections if d.id == self.target_id), None)
        cx, cy = self.config.image_centre_px
        if det is not None and abs(det.center[0] - cx) < self.tol and \
                abs(det.center[1] - cy) < self.tol:
            self.count += 1
        else:
            self.count = 0
        if self.count >= self.n_frames:
            self.count = 0
            self.fire("centred", f"{self.n_frames} centred frames")

    def step_settling(self):
        if self._see():
            self.fire("still", "counting rule")


def _machine(kind, world, vision="projected", seed=0):
    if kind == "machine":
        cfg = sim_config()
        cls, kw = TrackAndGrasp, {}
    else:
        frames, tol = {"seed-50x2px": (50, 2.0), "public-10x10px": (10, 10.0)}[kind]
        cfg = sim_config(require_stationary=False, centre_tol_px=tol)
        cls, kw = CountingRule, {"frames": frames, "tol": tol}
    v = None
    if vision == "projected":
        v = ProjectedVision(cfg.vision, world, seed=seed)
    m = cls(world.arm, cfg, clock=world.clock, vision=v, **kw)
    return m, v


def _feed(world, m, v):
    f = world.camera.read()
    if v is not None:
        v._frame = f
    m.step(f)


def _decided(m):
    return next((e.t for e in m.log.events if e.kind == "decision" and e.trigger == "grasp"),
                None)


def rest_to_decision(kind, runs, vision="projected"):
    """Seconds from the end of a 1 s slide (15 mm/s, random direction) to the grasp decision."""
    out, early = [], 0
    rng = np.random.default_rng(1)
    for i in range(runs):
        world = TrackWorld(Block(x=float(rng.uniform(-15, 15)), y=float(rng.uniform(225, 255))))
        m, v = _machine(kind, world, vision, seed=i)
        m.go()
        while world.clock.now() < 1.0:  # acquire and centre
            _feed(world, m, v)
        a = rng.uniform(0, 2 * math.pi)
        world.move_block(15 * math.cos(a), 15 * math.sin(a), until=world.clock.now() + 1.0)
        rest = world.clock.now() + 1.0
        while world.clock.now() < rest + 6.0 and _decided(m) is None:
            _feed(world, m, v)
        t = _decided(m)
        if t is not None and t < rest:
            early += 1
        elif t is not None:
            out.append(t - rest)
    return out, early


def false_grasps(kind, runs, seconds=4.0):
    """Runs (out of ``runs``) with a grasp decision while the block moves at 2-8 mm/s."""
    n = 0
    rng = np.random.default_rng(2)
    for i in range(runs):
        world = TrackWorld(Block(x=float(rng.uniform(-10, 10)), y=float(rng.uniform(230, 250))))
        m, v = _machine(kind, world, seed=100 + i)
        m.go()
        while world.clock.now() < 1.0:
            _feed(world, m, v)
        a, s = rng.uniform(0, 2 * math.pi), rng.uniform(2.0, 8.0)
        world.move_block(s * math.cos(a), s * math.sin(a))
        end = world.clock.now() + seconds
        while world.clock.now() < end and _decided(m) is None:
            _feed(world, m, v)
        n += _decided(m) is not None
    return n


def overhead(frames=300):
    """Median and p95 per-frame machine time excluding vision (real renderer + detector)."""
    world = TrackWorld(Block(x=10.0, y=245.0))
    m, _ = _machine("machine", world, vision="real")
    vt = []
    inner = m.vision.step

    def timed(*a, **k):
        t0 = time.perf_counter()
        r = inner(*a, **k)
        vt.append(time.perf_counter() - t0)
        return r

    m.vision.step = timed
    m.go()
    own = []
    for _ in range(frames):
        f = world.camera.read()
        _ = f.image, f.depth  # rendering is not part of the step
        n = len(vt)
        t0 = time.perf_counter()
        m.step(f)
        dt = time.perf_counter() - t0
        own.append(dt - (vt[-1] if len(vt) > n else 0.0))
        if m.is_in("grasping"):
            break
    own_us = sorted(x * 1e6 for x in own)
    return statistics.median(own_us), own_us[int(0.95 * (len(own_us) - 1))], len(own_us), \
        statistics.median(vt) * 1e3


def _fmt(xs):
    if not xs:
        return "none decided"
    xs = sorted(xs)
    return (f"median {statistics.median(xs):.2f} s, p90 {xs[int(0.9 * (len(xs) - 1))]:.2f} s, "
            f"max {xs[-1]:.2f} s ({len(xs)} decided)")


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--render", action="store_true", help="1. with the renderer (10 runs)")
    args = ap.parse_args(argv)
    kinds = ["machine", "seed-50x2px", "public-10x10px"]
    print(f"1. rest -> grasp decision, 30 fps, projected vision, {args.runs // 4} runs "
          "(target <= 0.5 s)")
    for k in kinds:
        xs, early = rest_to_decision(k, args.runs // 4)
        print(f"   {k:16s} {_fmt(xs)}; decided before rest: {early}")
    if args.render:
        xs, early = rest_to_decision("machine", 10, vision="real")
        print(f"   machine (rendered) {_fmt(xs)}; decided before rest: {early}")
    print(f"2. false grasp decisions, block moving 2-8 mm/s for 4 s, {args.runs} runs "
          "(target 0)")
    for k in kinds:
        print(f"   {k:16s} {false_grasps(k, args.runs)} / {args.runs}")
    med, p95, n, vis = overhead()
    print(f"3. machine overhead per frame (excluding vision): median {med:.0f} us, "
          f"p95 {p95:.0f} us over {n} frames; vision step median {vis:.1f} ms")


if __name__ == "__main__":
    main()
