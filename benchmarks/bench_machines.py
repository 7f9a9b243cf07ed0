"""State-machine figures: per-frame overhead, and pick-and-place on random simulated tables.

    python benchmarks/bench_machines.py [--scenes 100] [--runs 5]

(1) Machine overhead per frame: ``PickAndPlace.step`` while executing (no vision in that
state; the fake arm answers in memory), beside the cost of a perceiving step (tag + brick vision
at 640x480, decimate 1), medians of one pick cycle per run, range over ``--runs`` runs; and the
tag detector alone on those perceiving frames' images (decimate 1, ``quad_sigma`` 0 against the
machine's 0.8, interleaved per image). (3) On random simulated tables (the bundled seed layout,
one red, one white and one black brick at random places and yaws, not touching each other or the
tags): the share of bricks that end within 3 mm of their drop tag's centre, and the cycle time
per brick (virtual seconds from the first motion to the last release, divided by the bricks placed)
compared with a fixed-sleep sequence like the seed's, whose sleeps must cover the slowest motion
of each kind seen in all the scenes. (2) The executing frames that fire a transition (a motion
done, the next one started) against the quiet ones, median and p99, beside the way they ran
before (transitions' trigger, the path of each planned move checked again as it starts).
Prints measured figures only.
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

from armsm.pick import PickAndPlace  # noqa: E402
from armsm.run import run as run_loop  # noqa: E402
from armsm.sim import BUNDLED_SCENE, calibrate_world  # noqa: E402
from hal.simworld import world_from_file  # noqa: E402
from vision.detect import DetectorConfig, TagDetector  # noqa: E402
from vision.render import Brick  # noqa: E402

DROP = {"red": 3, "black": 2, "white": 1}


def random_world(seed: int):
    world = world_from_file(BUNDLED_SCENE, seed=seed)
    rng = np.random.default_rng(seed)
    bricks: list[Brick] = []
    for color in ("red", "white", "black"):
        while True:
            x, y = rng.uniform(165, 245), rng.uniform(-70, 70)
            clear_of_bricks = all(math.hypot(x - b.x_mm, y - b.y_mm) > 45 for b in bricks)
            clear_of_tags = all(math.hypot(x - t.x_mm, y - t.y_mm) > 55 for t in world.scene.tags)
            if clear_of_bricks and clear_of_tags:  # bricks do not lie on (or touch) the tags
                break
        bricks.append(Brick(color, float(x), float(y), float(rng.uniform(0, 180))))
    world.scene.bricks[:] = bricks
    return world


def run(world, timer: dict | None = None, images: list | None = None):
    table = calibrate_world(world)
    m = PickAndPlace(world.arm, table, clock=world.clock)
    durations: dict[str, list[float]] = {"move": [], "grip": [], "release": []}
    entered = {}

    def on_transition(ev):
        if ev.src.startswith("executing_") and ev.src in entered:
            durations[ev.src.split("_")[1]].append(ev.t - entered.pop(ev.src))
        if ev.dst.startswith("executing_"):
            entered[ev.dst] = ev.t

    m.on_transition(on_transition)
    m.semaphore("green")
    if timer is None:  # the library's run loop: one cycle
        run_loop(m, world.camera, until="cycle", max_time=20000 / world.fps)
    else:  # a loop of its own, to time each step alone
        while m.steps < 20000:
            frame = world.camera.read()
            if m.state == "perceiving":
                image = frame.image  # render outside the timed step: time the vision only
                if images is not None:
                    images.append(image)
            t0 = time.perf_counter()
            m.step(frame)
            timer.setdefault(m.state.split("_")[0], []).append(time.perf_counter() - t0)
            if m.cycles:
                break
    moving = [e.t for e in m.log.events if e.kind == "transition"
              and e.dst.startswith("executing")]
    first = moving[0] if moving else None
    tags = {t.id: t for t in world.scene.tags}
    errors = [math.hypot(b.x_mm - tags[DROP[b.color]].x_mm, b.y_mm - tags[DROP[b.color]].y_mm)
              for b in world.scene.bricks]
    release_t = [e.t for e in m.log.events if e.kind == "decision" and e.trigger == "placed"]
    cycle = (release_t[-1] - first) / len(release_t) if release_t and first else math.nan
    return errors, cycle, durations, len(m.placed)


def transition_frames(seed: int, old_paths: bool = False) -> tuple[list[float], list[float]]:
    """One pick-and-place cycle on ``random_world(seed)``, timing each ``step`` while executing:
    (the frames that fire a transition, the quiet ones), seconds. ``old_paths``: the way these
    frames ran before (transitions' own trigger for every transition, and the arm checking
    each move's path again when it starts, though the plan checked it)."""
    world = random_world(seed)
    table = calibrate_world(world)
    m = PickAndPlace(world.arm, table, clock=world.clock)
    if old_paths:
        m.routes = lambda: None  # fire through transitions' trigger
        world.arm.checked_moves.covers = lambda *a: False  # move_to checks every path again
    m.semaphore("green")
    fired, quiet = [], []
    while m.steps < 20000 and not m.cycles:
        frame = world.camera.read()
        if m.state == "perceiving":
            _ = frame.image
        src, n = m.state, len(m.log.events)
        t0 = time.perf_counter()
        m.step(frame)
        dt = time.perf_counter() - t0
        if src.startswith("executing"):
            moved = any(e.kind == "transition" for e in m.log.events[n:])
            (fired if moved else quiet).append(dt)
    return fired, quiet


def p99(values: list[float]) -> float:
    v = sorted(values)
    return v[min(len(v) - 1, math.ceil(0.99 * len(v)) - 1)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=100)
    ap.add_argument("--runs", type=int, default=5,
                    help="runs of the per-frame figure (1), interleaved runs of figure (2)")
    args = ap.parse_args()

    medians: dict[str, list[float]] = {}
    frames: dict[str, int] = {}
    images: list = []
    for r in range(args.runs):
        timer: dict[str, list[float]] = {}
        run(world_from_file(BUNDLED_SCENE), timer, images if r == 0 else None)
        for state, v in timer.items():
            medians.setdefault(state, []).append(statistics.median(v))
            frames[state] = len(v)
    print(f"(1) per-frame cost of PickAndPlace.step (median over the frames of one run, "
          f"range over {args.runs} runs):")
    for state in ("executing", "perceiving", "waiting"):
        if state in medians:
            v = sorted(medians[state])
            print(f"  {state:11s} {v[0] * 1e3:8.3f} - {v[-1] * 1e3:8.3f} ms "
                  f"({frames[state]} frames a run)")
    detectors = {s: TagDetector(DetectorConfig(quad_decimate=1.0, quad_sigma=s))
                 for s in (0.0, 0.8)}
    det: dict[float, list[float]] = {0.0: [], 0.8: []}
    for r in range(args.runs):
        times: dict[float, list[float]] = {0.0: [], 0.8: []}
        for i, image in enumerate(images):
            for s in (0.0, 0.8) if (r + i) % 2 == 0 else (0.8, 0.0):
                t0 = time.perf_counter()
                detectors[s].detect(image)
                times[s].append(time.perf_counter() - t0)
        for s in det:
            det[s].append(statistics.median(times[s]))
    print(f"  tag detector alone on the {len(images)} perceiving images (640x480, decimate 1), "
          f"median per run, range over {args.runs} runs:")
    for s in (0.0, 0.8):
        v = sorted(det[s])
        print(f"    quad_sigma {s:.1f}  {v[0] * 1e3:8.1f} - {v[-1] * 1e3:8.1f} ms")

    runs: dict[str, list[tuple[float, float, float]]] = {"now": [], "before": []}
    for r in range(args.runs):
        for how in ("now", "before") if r % 2 == 0 else ("before", "now"):
            fired, quiet = [], []
            for seed in range(5):  # 5 tables: ~125 transition frames
                f, q = transition_frames(seed, old_paths=how == "before")
                fired += f
                quiet += q
            runs[how].append((statistics.median(fired), p99(fired), statistics.median(quiet)))
    print(f"(2) executing frames that fire a transition ({len(fired)} per run, 5 tables), "
          f"range over {args.runs} interleaved runs:")
    for how, label in (("now", "now"), ("before", "transitions' trigger + path re-check")):
        med, top, q = (sorted(x[i] for x in runs[how]) for i in range(3))
        print(f"  {label:38s} median {med[0] * 1e3:.3f}-{med[-1] * 1e3:.3f} ms, "
              f"p99 {top[0] * 1e3:.3f}-{top[-1] * 1e3:.3f} ms "
              f"(quiet frames: median {q[0] * 1e3:.3f}-{q[-1] * 1e3:.3f} ms)")

    all_errors, cycles, placed = [], [], 0
    worst = {"move": 0.0, "grip": 0.0, "release": 0.0}
    steps_per_brick = {"move": 6, "grip": 1, "release": 1}
    t0 = time.perf_counter()
    for seed in range(args.scenes):
        errors, cycle, durations, n = run(random_world(seed))
        all_errors += errors
        placed += n
        if not math.isnan(cycle):
            cycles.append(cycle)
        for k, v in durations.items():
            worst[k] = max([worst[k], *v])
    within = sum(e <= 3.0 for e in all_errors)
    fixed = sum(worst[k] * n for k, n in steps_per_brick.items())
    print(f"(3) {args.scenes} random tables, {len(all_errors)} bricks "
          f"({time.perf_counter() - t0:.0f} s wall):")
    print(f"  placed within 3 mm of their tag: {within}/{len(all_errors)} "
          f"= {100 * within / len(all_errors):.1f} %  (placed at all: {placed})")
    print(f"  placement error: mean {np.mean(all_errors):.2f} mm, max {np.max(all_errors):.2f} mm")
    print(f"  cycle time per brick: median {statistics.median(cycles):.2f} s, "
          f"max {max(cycles):.2f} s (event-driven)")
    print(f"  fixed-sleep sequence (sleeps = slowest motion of each kind seen: move "
          f"{worst['move']:.2f} s, grip {worst['grip']:.2f} s, release {worst['release']:.2f} s):"
          f" {fixed:.2f} s per brick")


if __name__ == "__main__":
    main()
