"""What the live view costs a pick run, and how fast a state change reaches a page.

    python benchmarks/bench_view.py [--rounds 5] [--speed 2] [--browser]

**Cost.** The closed-loop simulator's pick cycle (3 bricks), paced at ``--speed`` simulated
seconds per wall second, run three ways in each round (shuffled order, so a shared machine's
load falls on all alike): no view; a view served but no page open; a view with one page open
(``armsm.view.client.ViewClient`` in a process of its own, as a browser is: it takes every
status and every frame, acknowledging each as a page does). The figure is the machine's
per-frame cost: the seconds the run loop's thread spends per frame in the camera read, the
machine's step and the hooks (the view's ``on_step`` included), measured around each
iteration minus the pacing sleep. The camera's frames carry images rendered once beforehand
(eight views of the table, in turn), as a real camera delivers every frame's image whether or
not a page asks for it; left to itself the simulator renders a frame (about 0.05-0.1 s here)
only when the machine or the view looks at it, and the view's figure would be mostly the
simulator's drawing. That case, the view on the plain simulator, is what ``frame_budget``
bounds: the view takes a frame that cost T seconds to get at most every T / budget seconds.
Printed: median per-frame ms of each way (median, min and max across rounds) and the extra
cost of a watched view against no view (target <= 5 %), and the frames the page got per
second (target: 10). Also the mean CPU time of the run loop's thread per frame
(``time.thread_time``): the work the view adds to the machine's thread, without the time the
thread waits for a core that the server's thread or the page's process holds.

**Latency.** Every transition of those runs, from the moment the machine logged it (wall
clock, a transition listener) to the moment the page's client received the status that
carried it: p50, p95 and max across all runs (target <= 100 ms on loopback). With
``--browser``, also once in headless Chromium (Debian's package, Playwright), the event's
arrival taken by the page's script (``Date.now()``). Prints measured figures only.
"""

from __future__ import annotations

import argparse
import json
import random
import shutil
import statistics
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


#: the page, in a process of its own as a browser is: connects, prints "ready", and when its
#: standard input closes prints what it received (event arrival times, frames) as JSON
PAGE = """
import json, sys
from armsm.view.client import ViewClient
c = ViewClient(sys.argv[1], keep_frames=False)
print("ready", flush=True)
sys.stdin.read()
c.close()
print(json.dumps({"arrived": c.arrived, "frames": c.frame_count}), flush=True)
"""


class PageProcess:
    """``PAGE`` run in a child process (``armsm.view.client.ViewClient``)."""

    def __init__(self, url: str) -> None:
        import subprocess

        self.proc = subprocess.Popen([sys.executable, "-c", PAGE, url], cwd=ROOT, text=True,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        assert self.proc.stdout.readline().strip() == "ready", "the page did not connect"

    def close(self) -> dict:
        out, _ = self.proc.communicate("", timeout=30)
        return json.loads(out)


#: frames rendered once and delivered again, as a real camera delivers its images
IMAGES: dict[str, list] = {}


class Delivered:
    """A simulator's frame with an image already there (the simulator renders on demand; a
    real camera's frame has its image whether or not anything looks at it)."""

    def __init__(self, frame, image) -> None:
        self._frame, self.image = frame, image

    def __getattr__(self, name: str):
        return getattr(self._frame, name)


def sim_pick():
    """(world, machine, logged): the simulator's pick machine, and the wall time of every event
    it logs, in the log's order (a transition and a decision listener)."""
    from armsm.pick import PickAndPlace
    from armsm.sim import BUNDLED_SCENE, calibrate_world
    from hal.simworld import world_from_file

    world = world_from_file(BUNDLED_SCENE)
    machine = PickAndPlace(world.arm, calibrate_world(world), clock=world.arm.clock)
    logged: list[float] = []
    machine.on_transition(lambda ev: logged.append(time.time()))
    machine.on_decision(lambda ev: logged.append(time.time()))
    return world, machine, logged


def one_run(way: str, speed: float) -> dict:
    from armsm.run import run
    from armsm.view import serve_machine

    world, machine, logged = sim_pick()
    view = page = None
    if way != "none":
        view = serve_machine(machine, "127.0.0.1:0")
        if way == "watched":
            page = PageProcess(view.url)
    costs: list[float] = []
    cpu: list[float] = []
    state = {"t": None, "cpu": None}
    camera = world.camera
    read = camera.read
    images = IMAGES.setdefault("table", [read().image for _ in range(8)])

    def timed_read():
        state["t"] = time.perf_counter()
        state["cpu"] = time.thread_time()
        frame = read()
        return Delivered(frame, images[frame.index % len(images)])

    camera.read = timed_read

    def on_step(m, item):
        if view is not None:
            view.on_step(m, item)
        costs.append(time.perf_counter() - state["t"])
        cpu.append(time.thread_time() - state["cpu"])

    machine.semaphore("green")
    wall = time.monotonic()
    result = run(machine, camera, until="cycle", speed=speed, on_step=on_step, max_time=120.0)
    wall = time.monotonic() - wall
    time.sleep(0.3)
    out = {"ok": result.ok, "per_frame_ms": 1000 * statistics.median(costs),
           "mean_ms": 1000 * statistics.fmean(costs), "wall_s": wall,
           "cpu_ms": 1000 * statistics.fmean(cpu)}
    if page is not None:
        got = page.close()
        is_transition = [e.kind == "transition" for e in machine.log.events]
        out["latency_ms"] = [1000 * (a - t) for a, t, tr in
                             zip(got["arrived"], logged, is_transition, strict=False) if tr]
        out["fps"] = got["frames"] / wall
    if view is not None:
        view.close()
    return out


def browser_latency(speed: float) -> list[float] | None:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        print("browser: no Chromium installed, skipped")
        return None
    from playwright.sync_api import sync_playwright

    from armsm.run import run
    from armsm.view import serve_machine

    world, machine, logged = sim_pick()
    view = serve_machine(machine, "127.0.0.1:0")
    done = threading.Event()
    result: dict = {}

    def drive() -> None:
        while view.model.viewers == 0 and not done.is_set():
            time.sleep(0.05)
        time.sleep(0.5)
        machine.semaphore("green")
        result["run"] = run(machine, world.camera, until="cycle", speed=speed,
                            on_step=view.on_step)
        done.set()

    t = threading.Thread(target=drive, daemon=True)
    t.start()
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=exe, args=["--no-sandbox"])
        page = browser.new_page()
        page.goto(view.url)
        done.wait(300)
        time.sleep(0.5)
        got = page.evaluate("window.armsmView.events.map(e => [e.kind, e.received_ms])")
        browser.close()
    view.close()
    return [ms - 1000 * w for (kind, ms), w in zip(got, logged, strict=False)
            if kind == "transition"]


def spread(values: list[float], fmt: str = "{:.2f}") -> str:
    return (f"{fmt.format(statistics.median(values))} "
            f"({fmt.format(min(values))}-{fmt.format(max(values))})")


def pct(values: list[float], q: float) -> float:
    v = sorted(values)
    return v[min(len(v) - 1, int(q * len(v)))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--speed", type=float, default=2.0)
    ap.add_argument("--browser", action="store_true")
    args = ap.parse_args()
    ways = ["none", "served", "watched"]
    res: dict[str, list[dict]] = {w: [] for w in ways}
    for _ in range(args.rounds):
        order = ways[:]
        random.shuffle(order)
        for w in order:
            r = one_run(w, args.speed)
            assert r["ok"], f"the {w} run failed"
            res[w].append(r)
    print(f"pick cycle on the simulator at speed {args.speed:g}, {args.rounds} rounds "
          "(median per-frame ms of the run loop's thread: median (min-max) across rounds)")
    for w in ways:
        print(f"  {w:8s} {spread([r['per_frame_ms'] for r in res[w]])} ms per frame")
    extra = [100 * (b["per_frame_ms"] / a["per_frame_ms"] - 1)
             for a, b in zip(res["none"], res["watched"], strict=True)]
    idle = [100 * (b["per_frame_ms"] / a["per_frame_ms"] - 1)
            for a, b in zip(res["none"], res["served"], strict=True)]
    print(f"  a watched view adds {spread(extra, '{:+.1f}')} % per frame (target <= 5 %); "
          f"served, no page: {spread(idle, '{:+.1f}')} %")
    means = [100 * (b["mean_ms"] / a["mean_ms"] - 1)
             for a, b in zip(res["none"], res["watched"], strict=True)]
    print(f"  (mean per frame, watched against none: {spread(means, '{:+.1f}')} %)")
    for w in ways:
        print(f"  {w:8s} {spread([r['cpu_ms'] for r in res[w]], '{:.3f}')} ms of the thread's "
              "CPU time per frame (mean)")
    cpus = [100 * (b["cpu_ms"] / a["cpu_ms"] - 1)
            for a, b in zip(res["none"], res["watched"], strict=True)]
    print(f"  the machine thread's CPU time per frame, watched against none: "
          f"{spread(cpus, '{:+.1f}')} %")
    print(f"  frames the page got: {spread([r['fps'] for r in res['watched']], '{:.1f}')} "
          "per second (bound: 10)")
    lat = [x for r in res["watched"] for x in r["latency_ms"]]
    print(f"state change -> page (WebSocket client), {len(lat)} transitions: p50 "
          f"{pct(lat, 0.5):.1f} ms, p95 {pct(lat, 0.95):.1f} ms, max {max(lat):.1f} ms "
          "(target <= 100 ms)")
    if args.browser:
        b = browser_latency(args.speed)
        if b:
            print(f"state change -> page in headless Chromium, {len(b)} transitions: p50 "
                  f"{pct(b, 0.5):.1f} ms, p95 {pct(b, 0.95):.1f} ms, max {max(b):.1f} ms")


if __name__ == "__main__":
    main()
