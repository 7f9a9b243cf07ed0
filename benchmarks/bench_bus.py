"""Bus figures: semaphore-to-first-arm-command latency and detection messages per second, over
zenoh between processes on loopback, beside the in-process bus.

    python benchmarks/bench_bus.py [--cycles 200] [--seconds 3]

(1) Latency: the arm process runs ``PickAndPlace`` on the simulator behind a ``MachineLink``,
paused mid-plan (its plan made long by repeating its moves). The benchmark publishes a green
semaphore and the time the arm process calls ``arm.move_to`` (``time.perf_counter``: the
system-wide monotonic clock on Linux, so comparable across processes) is sent back; then red,
and it pauses again after that motion. The arm process waits in ``link.pump(timeout)`` (the
queue wakes it as soon as zenoh's thread delivers). In-process: the same machine and link on an
``inproc://`` bus, ``publish`` then ``pump`` on one thread. (2) Detections: one process
publishes the detections body a camera process (``armsm camera --table``) sends for the seed
table — a real ``VisionResult`` (5 tags, their tracks) and its located ``Observation`` (5 tags,
3 bricks) — as fast as it can; another receives, validates and parses them (``DetectionFeed``).
Prints measured figures only.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from armsm.bus import Message, open_bus  # noqa: E402
from armsm.bus.link import DetectionFeed, MachineLink, detections_body  # noqa: E402
from armsm.pick import PickAndPlace  # noqa: E402
from armsm.run import run  # noqa: E402
from armsm.sim import BUNDLED_SCENE, calibrate_world  # noqa: E402
from hal.simworld import world_from_file  # noqa: E402


def paused_arm(uri: str):
    """(world, machine, link, command times) with the machine paused mid-plan."""
    world = world_from_file(BUNDLED_SCENE)
    m = PickAndPlace(world.arm, calibrate_world(world), clock=world.clock)
    link = MachineLink(m, open_bus(uri, role="arm"))
    m.semaphore("green")
    run(m, world.camera, until=lambda mm: mm.is_in("executing"))
    moves = [s for s in m.plan.steps if s.kind == "move"]
    m.plan.steps[m.index + 1:] = moves * 400
    m.semaphore("red")
    settle(world, m)
    sent: list[float] = []
    move_to = world.arm.move_to

    def timed_move_to(*a, **k):
        sent.append(time.perf_counter())
        return move_to(*a, **k)

    world.arm.move_to = timed_move_to
    return world, m, link, sent


def settle(world, m) -> None:
    """Step until the machine is paused again (the motion finishes on the virtual clock)."""
    run(m, world.camera, until=lambda mm: mm.state == "paused")


def arm_side(uri: str) -> None:
    world, m, link, sent = paused_arm(uri)
    link.bus.announce("bench-arm")
    reported = 0
    while True:
        link.pump(0.05)
        if len(sent) > reported:
            reported = len(sent)
            link.bus.publish("state", {"bench_cmd_t": sent[-1]})
        if link.wanted == "red" and m.state != "paused":
            settle(world, m)
            link.bus.publish("state", {"bench_ready": True})


def wait_body(bus, key: str, timeout: float = 5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for x in bus.poll(0.05):
            if isinstance(x, Message) and key in x.body:
                return x.body[key]
    raise TimeoutError(key)


def latency_zenoh(cycles: int) -> list[float]:
    uri, peer = _uris()
    arm = subprocess.Popen([sys.executable, __file__, "--arm-side", uri])
    try:
        with open_bus(peer, role="carrier") as b:
            b.subscribe("state")
            b.watch_presence()
            end = time.monotonic() + 30
            while not any(getattr(x, "role", "") == "bench-arm" for x in b.poll(0.1)):
                if time.monotonic() > end:
                    raise TimeoutError("arm process")
            time.sleep(0.5)
            out = []
            for _ in range(cycles):
                t0 = time.perf_counter()
                b.publish("semaphore", {"color": "green"})
                out.append(wait_body(b, "bench_cmd_t") - t0)
                b.publish("semaphore", {"color": "red"})
                wait_body(b, "bench_ready")
            return out
    finally:
        arm.kill()
        arm.wait()


def latency_inproc(cycles: int) -> list[float]:
    world, m, link, sent = paused_arm("inproc://bench")
    out = []
    with open_bus("inproc://bench", role="carrier") as b:
        for _ in range(cycles):
            t0 = time.perf_counter()
            b.publish("semaphore", {"color": "green"})
            link.pump()
            out.append(sent[-1] - t0)
            b.publish("semaphore", {"color": "red"})
            link.pump()
            settle(world, m)
    return out


def detection_body() -> dict:
    from armsm.pick import PickMachineConfig
    from armsm.sim import calibrate_world

    world = world_from_file(BUNDLED_SCENE)
    p = PickMachineConfig().perception(calibrate_world(world))
    for _ in range(3):
        obs = p.observe(world.camera.read())
    return detections_body(p.last_result, obs)


def camera_side(uri: str, seconds: float) -> None:
    body = detection_body()
    with open_bus(uri, role="camera") as b:
        b.announce()
        time.sleep(1.0)
        n, end = 0, time.perf_counter() + seconds
        while time.perf_counter() < end:
            b.publish("detections", body)
            n += 1
        time.sleep(0.3)
        b.publish("state", {"bench_sent": n, "seconds": seconds})
        time.sleep(0.5)


def detections_zenoh(seconds: float) -> tuple[float, float, int]:
    uri, peer = _uris()
    with open_bus(uri, role="arm") as b:
        b.subscribe("detections", "state")
        feed = DetectionFeed(b)
        cam = subprocess.Popen([sys.executable, __file__, "--camera-side", peer, str(seconds)])
        try:
            got, first, last, sent = 0, None, None, None
            end = time.monotonic() + seconds + 40
            while sent is None and time.monotonic() < end:
                for x in b.poll(0.1):
                    if x.topic == "detections":
                        feed.accept(x)
                        got += len(feed.take())
                        last = time.perf_counter()
                        first = first or last
                    elif "bench_sent" in x.body:
                        sent = x.body["bench_sent"]
            span = (last - first) if first and last and last > first else float("nan")
            return sent / seconds, got / span, got
        finally:
            cam.kill()
            cam.wait()


def detections_inproc(seconds: float) -> float:
    body = detection_body()
    with open_bus("inproc://det", role="camera") as cam, open_bus("inproc://det") as arm:
        feed = DetectionFeed(arm)
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            cam.publish("detections", body)
            feed.update()
            n += len(feed.take())
        return n / (time.perf_counter() - t0)


def _uris() -> tuple[str, str]:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ep = f"tcp/127.0.0.1:{port}"
    return f"zenoh://bench{port}?listen={ep}&connect={ep}", f"zenoh://bench{port}?connect={ep}"


def report(name: str, xs: list[float]) -> None:
    ms = sorted(x * 1e3 for x in xs)
    p = [ms[min(len(ms) - 1, int(q * len(ms)))] for q in (0.5, 0.9, 0.99)]
    print(f"  {name:<26} n={len(ms):4d}  median {p[0]:7.3f} ms  p90 {p[1]:7.3f} ms  "
          f"p99 {p[2]:7.3f} ms  max {ms[-1]:7.3f} ms  mean {statistics.fmean(ms):7.3f} ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=200)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--arm-side", metavar="URI")
    ap.add_argument("--camera-side", nargs=2, metavar=("URI", "SECONDS"))
    args = ap.parse_args()
    if args.arm_side:
        return arm_side(args.arm_side)
    if args.camera_side:
        return camera_side(args.camera_side[0], float(args.camera_side[1]))
    print("semaphore green -> first arm command (arm.move_to), target p99 <= 5 ms on loopback:")
    report("in-process (one thread)", latency_inproc(args.cycles))
    report("zenoh, two processes", latency_zenoh(args.cycles))
    body = detection_body()
    import json

    print(f"detections ({len(body['tags'])} tags, {len(body['located']['bricks'])} bricks "
          f"located, {len(json.dumps(body))} B body), {args.seconds:g} s:")
    print(f"  in-process                 {detections_inproc(args.seconds):9.0f} msg/s")
    sent, got, n = detections_zenoh(args.seconds)
    print(f"  zenoh, two processes       published {sent:9.0f} msg/s, received {got:9.0f} msg/s "
          f"({n} of {round(sent * args.seconds)} received)")


if __name__ == "__main__":
    main()
