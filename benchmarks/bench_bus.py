"""Bus figures: semaphore-to-first-arm-command latency (alone, and with extra listener
processes on the cell), detections from several cameras at 30 fps (the age of what the arm
takes), and detection messages per second; zenoh between processes on loopback, beside the
in-process bus.

    python benchmarks/bench_bus.py [--runs 3] [--cycles 200] [--listeners 8] [--listener echo|poll]
                                   [--cameras 8] [--seconds 5] [--fps 30] [--flood-seconds 3]
                                   [--skip latency,paced,flood]
                                   [--listener-priority normal] [--gap-ms 100]   # diagnostics

(about 2-2.5 minutes with the defaults on a shared 2-core VM).

Every zenoh process opens the same URI, the default topology on one machine:
``zenoh://benchPORT?hub=tcp/127.0.0.1:PORT`` (PORT: a free loopback port per run; the main
process opens first, so it holds the hub; the others mesh by gossip).

(1) Latency: the arm process runs ``PickAndPlace`` on the simulator behind a ``MachineLink``,
paused mid-plan (its plan made long by repeating its moves). The main process, announced as the
carrier, publishes a green semaphore and the time the arm process calls ``arm.move_to``
(``time.perf_counter``: the system-wide monotonic clock on Linux, so comparable across
processes) is sent back; then red, and it pauses again after that motion. The arm process waits
in ``link.pump(timeout)`` (the queue wakes it as soon as zenoh's thread delivers). With
``--listeners N``: N more processes on the cell, each subscribed to every topic and to presence
(``armsm bus echo --bus URI``, printing every message to a file; ``--listener poll``: a process
that opens the bus and polls, decoding every message); runs with 0 and with N listeners
alternate (``--runs`` of each, fresh processes every run). Each run also prints when the arm
process's zenoh callback queued the green (so the latency splits into delivery and the arm's
own handling), how long the carrier's ``publish()`` took, and the CPU (cores) the arm, the
listeners and the carrier used during the cycles. The listeners run at ``armsm bus echo``'s
default priority, ``idle`` (``--listener-priority low``: nice 19; ``normal``: they compete with
the arm for the CPU); ``--gap-ms`` waits between cycles (idle listeners when the green comes).
In-process: the same machine and link on an ``inproc://`` bus, ``publish`` then ``pump`` on one
thread.

(2) Detections at 30 fps: ``--cameras N`` processes, each publishing through
``publish_detections`` the body a camera process (``armsm camera --table``) sends for the seed
table (5 tags and their tracks, 3 bricks and 5 tags located), paced on the wall clock at
``--fps`` with a random phase per camera; a camera that falls more than a frame behind skips
to the newest frame, as a real one would. ``latency_s`` is how late the camera publishes the
frame after it was due (its "capture"), so an observation's ``age_s`` counts from its capture.
The main process is the arm side: a ``DetectionFeed`` behind a ``MachineLink`` (so detections
are accepted from peers present as cameras) pumped while it waits, and ``take()`` once every
frame period (1/fps s on the wall clock), as the run loop takes observations at 30 fps.
Figures: ``age_s`` at take time (p50/p99/max), the share older than two frame periods,
observations replaced before a take (latest wins), received of sent, and how late the takes
were. Runs with N cameras and with 1 alternate. With one camera at the takes' own rate, the
age hardly varies within a run: it is set by the phase between the camera and the takes (0 to
one period, different every run).

(3) Flood: one process publishes that body as fast as it can; another receives, validates and
parses it (``DetectionFeed``).

Prints measured figures only; targets are printed beside them, not asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from armsm.bus import Message, Presence, open_bus  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ARMSM = Path(sys.executable).with_name("armsm")
_TICK = os.sysconf("SC_CLK_TCK")


# -- the arm process of the latency figure ---------------------------------------------------------
def paused_arm(uri: str):
    """(world, machine, link, command times) with the machine paused mid-plan."""
    from armsm.bus.link import MachineLink
    from armsm.pick import PickAndPlace
    from armsm.run import run
    from armsm.sim import BUNDLED_SCENE, calibrate_world
    from hal.simworld import world_from_file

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
    from armsm.run import run

    run(m, world.camera, until=lambda mm: mm.state == "paused")


def arm_side(uri: str) -> None:
    world, m, link, sent = paused_arm(uri)
    # when zenoh's thread queued each semaphore (the bus's callback only queues it)
    received: list[float] = [float("nan")]
    q = link.bus._queue
    put = q.put

    def stamped_put(item, *a, **k):
        if item[0] == "msg" and item[1] == "semaphore":
            received.append(time.perf_counter())
        put(item, *a, **k)

    q.put = stamped_put
    link.bus.announce("bench-arm")
    reported = 0
    while True:
        link.pump(0.05)
        if len(sent) > reported:
            reported = len(sent)
            link.bus.publish("state", {"bench_cmd_t": sent[-1], "bench_rx_t": received[-1]})
        if link.wanted == "red" and m.state != "paused":
            settle(world, m)
            link.bus.publish("state", {"bench_ready": True})


def listener_side(uri: str) -> None:
    """A listener that opens the bus, subscribes to everything and polls (``--listener poll``);
    prints how many messages it received when interrupted."""
    n = 0
    b = open_bus(uri, role="listener")
    try:
        b.subscribe("*")
        b.watch_presence()
        b.announce()
        while True:
            n += sum(isinstance(x, Message) for x in b.poll(0.1))
    except KeyboardInterrupt:
        pass
    finally:
        b.close()
        print(json.dumps({"received": n}), flush=True)


def wait_body(bus, key: str, timeout: float = 5.0) -> dict:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for x in bus.poll(0.05):
            if isinstance(x, Message) and key in x.body:
                return x.body
    raise TimeoutError(key)


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (0 when it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / _TICK


def start_listeners(uri: str, n: int, kind: str, folder: str, priority: str = "idle") -> list:
    out = []
    for i in range(n):
        path = os.path.join(folder, f"listener{i}.out")
        f = open(path, "w")  # noqa: SIM115 - closed in stop_listeners
        cmd = ([str(ARMSM), "bus", "echo", "--bus", uri, "--priority", priority]
               if kind == "echo" else [sys.executable, __file__, "--listener-side", uri])
        pre = None if kind == "echo" or priority == "normal" else (  # as echo does it
            lambda: (os.setpriority(os.PRIO_PROCESS, 0, 19), priority == "idle" and
                     os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))))
        out.append((subprocess.Popen(cmd, stdout=f, stderr=subprocess.DEVNULL, preexec_fn=pre),
                    f, path))
    return out


def stop_listeners(listeners: list, kind: str) -> list[int]:
    """Interrupt the listeners; the messages each received (echo: lines with a topic)."""
    for p, _, _ in listeners:
        p.send_signal(signal.SIGINT)
    counts = []
    for p, f, path in listeners:
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
        f.close()
        lines = Path(path).read_text().splitlines()
        if kind == "echo":
            counts.append(sum('"topic"' in ln[:12] for ln in lines))
        else:
            counts.append(json.loads(lines[-1])["received"] if lines else -1)
    return counts


def latency_zenoh(cycles: int, listeners: int = 0, kind: str = "echo", priority: str = "idle",
                  gap_s: float = 0.0) -> dict:
    """One run: the latencies (s), what each listener received, CPU use during the cycles."""
    uri = hub_uri("lat")
    with open_bus(uri, role="carrier") as b, tempfile.TemporaryDirectory() as tmp:
        b.announce()  # the arm acts on a semaphore only from a sender present as a carrier
        b.subscribe("state")
        b.watch_presence()
        arm = subprocess.Popen([sys.executable, __file__, "--arm-side", uri])
        lis = start_listeners(uri, listeners, kind, tmp, priority)
        try:
            present: set[str] = set()
            end = time.monotonic() + 60
            while True:
                for x in b.poll(0.1):
                    if isinstance(x, Presence) and x.alive:
                        present.add(x.role)
                        if x.role == "listener":
                            present.add(x.sender)
                ready = sum(os.path.getsize(p) > 0 for _, _, p in lis) if kind == "echo" else \
                    sum(1 for s in present if s.startswith("listener-"))
                if "bench-arm" in present and ready >= listeners:
                    break
                if time.monotonic() > end:
                    raise TimeoutError(f"arm process and {listeners} listeners "
                                       f"({ready} ready)")
            time.sleep(0.5)
            b.poll()
            pids = [p.pid for p, _, _ in lis]
            cpu0 = [cpu_s(arm.pid), sum(map(cpu_s, pids)), time.process_time()]
            w0 = time.perf_counter()
            out, rx, put = [], [], []
            for _ in range(cycles):
                t0 = time.perf_counter()
                b.publish("semaphore", {"color": "green"})
                put.append(time.perf_counter() - t0)
                got = wait_body(b, "bench_cmd_t")
                out.append(got["bench_cmd_t"] - t0)
                rx.append(got["bench_rx_t"] - t0)
                b.publish("semaphore", {"color": "red"})
                wait_body(b, "bench_ready")
                if gap_s:
                    time.sleep(gap_s)
            wall = time.perf_counter() - w0
            cpu1 = [cpu_s(arm.pid), sum(map(cpu_s, pids)), time.process_time()]
            load = [(c1 - c0) / wall for c0, c1 in zip(cpu0, cpu1)]
            time.sleep(0.5)  # the listeners catch up before they are counted
        finally:
            arm.kill()
            arm.wait()
            counts = stop_listeners(lis, kind)
    return {"lat": out, "rx": rx, "put": put, "received": counts, "cores": load, "wall": wall}


def latency_inproc(cycles: int) -> list[float]:
    world, m, link, sent = paused_arm("inproc://bench")
    out = []
    with open_bus("inproc://bench", role="carrier") as b:
        b.announce()
        for _ in range(cycles):
            t0 = time.perf_counter()
            b.publish("semaphore", {"color": "green"})
            link.pump()
            out.append(sent[-1] - t0)
            b.publish("semaphore", {"color": "red"})
            link.pump()
            settle(world, m)
    return out


# -- detections ----------------------------------------------------------------------------------
def detection_body() -> dict:
    from armsm.bus.link import detections_body
    from armsm.pick import PickMachineConfig
    from armsm.sim import BUNDLED_SCENE, calibrate_world
    from hal.simworld import world_from_file

    world = world_from_file(BUNDLED_SCENE)
    p = PickMachineConfig().perception(calibrate_world(world))
    for _ in range(3):
        obs = p.observe(world.camera.read())
    return detections_body(p.last_result, obs)


def stand_ins(body: dict):
    """(result, observation) with the attributes ``publish_detections`` reads, rebuilt from a
    detections body (numpy arrays where the vision step has them), so a camera process need not
    import the vision stack."""
    from types import SimpleNamespace

    import numpy as np

    result = SimpleNamespace(
        timestamp=body["frame_t"],
        detections=[SimpleNamespace(id=t["id"], center=np.array(t["center"]),
                                    corners=np.array(t["corners"])) for t in body["tags"]],
        tracks=[SimpleNamespace(tag_id=t["id"], serial=t["serial"], center=np.array(t["center"]),
                                velocity=np.array(t["velocity"]), stationary=t["stationary"])
                for t in body["tracks"]])
    located = body["located"]
    return result, SimpleNamespace(as_dict=lambda: dict(located))


def camera_side(uri: str, seconds: float) -> None:
    """Flood: publish the body as fast as possible for ``seconds``."""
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


def paced_camera_side(uri: str, body_file: str, fps: float, phase: float) -> None:
    """A camera at ``fps``: announce, wait for ``T0 SECONDS`` on stdin (monotonic clock), then
    publish a frame at every T0 + phase + k / fps until T0 + SECONDS; print what it did."""
    from armsm.bus.link import detections_body, publish_detections

    result, obs = stand_ins(json.loads(Path(body_file).read_text()))
    detections_body(result, obs)  # its lazy imports, done before the first frame
    period = 1.0 / fps
    with open_bus(uri, role="camera") as b:
        b.announce()
        t0, seconds = map(float, sys.stdin.readline().split())
        sent = skipped = k = 0
        lags = []
        while True:
            due = t0 + phase + k * period
            if due >= t0 + seconds:
                break
            if (wait := due - time.monotonic()) > 0:
                time.sleep(wait)
            now = time.monotonic()
            if now - due >= period:  # fell behind: the newest frame is the one to send
                behind = int((now - due) / period)
                skipped += behind
                k += behind
                due += behind * period
            result.timestamp = due
            lags.append(now - due)
            publish_detections(b, result, obs, latency_s=max(0.0, time.monotonic() - due))
            sent += 1
            k += 1
        time.sleep(0.3)
        lags.sort()
        print(json.dumps({"sent": sent, "skipped": skipped,
                          "lag_p99": lags[int(0.99 * len(lags))] if lags else 0.0}), flush=True)


def consumer_machine():
    from armsm.core import MachineBase

    class Consumer(MachineBase):
        """The arm side's machine, for its ``MachineLink`` (no motion: takes are counted
        outside)."""

        INITIAL = "consuming"
        STATES = ["consuming", "fault", "stopped"]
        TRANSITIONS: list = []

        def summary(self) -> dict:
            return {"state": self.state}

    return Consumer()


def detections_paced(cameras: int, seconds: float, fps: float, body_file: str,
                     seed: int) -> dict:
    """One run of ``cameras`` paced cameras and the arm side taking once per frame period."""
    from armsm.bus.link import DetectionFeed, MachineLink

    uri = hub_uri("det")
    period = 1.0 / fps
    rnd = random.Random(seed)
    with open_bus(uri, role="arm") as bus:
        link = MachineLink(consumer_machine(), bus)
        feed = DetectionFeed(bus, link)
        delivery: list[float] = []  # capture -> accepted by the feed (s)
        accept = feed.accept

        def timed_accept(msg: Message) -> None:
            accept(msg)
            lat = msg.body.get("latency_s", 0.0)
            delivery.append(time.time() - (msg.t - lat))

        feed.accept = timed_accept
        procs = [subprocess.Popen([sys.executable, __file__, "--paced-camera-side", uri,
                                   body_file, str(fps), repr(rnd.uniform(0, period))],
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
                 for _ in range(cameras)]
        try:
            end = time.monotonic() + 60
            while sum(r == "camera" for r in link.peers.values()) < cameras:
                link.pump(0.1)
                if time.monotonic() > end:
                    raise TimeoutError(f"{cameras} cameras")
            settle_end = time.monotonic() + 0.5
            while (left := settle_end - time.monotonic()) > 0:
                link.pump(left)
            t0 = time.monotonic() + 0.3
            for p in procs:
                p.stdin.write(f"{t0!r} {seconds!r}\n")
                p.stdin.flush()
            pids = [p.pid for p in procs]
            cpu0, w0 = [time.process_time(), sum(map(cpu_s, pids))], time.monotonic()
            ages, late, taken, empty, skipped_ticks = [], [], 0, 0, 0
            tick, stop = t0 + 0.1, t0 + seconds
            first = True
            while tick <= stop:
                while (left := tick - time.monotonic()) > 0:
                    link.pump(left)
                link.pump(0.0)
                got = feed.take()
                late.append(time.monotonic() - tick)
                if first:  # the window starts after this take
                    first = False
                    received0, replaced0 = feed.received, feed.replaced
                    delivery.clear()
                else:
                    ages.extend(o.age_s for o in got)
                    taken += len(got)
                    empty += not got
                tick += period
                while tick < time.monotonic() - period:  # more than a period behind: skip
                    tick += period
                    skipped_ticks += 1
            received_w, replaced = feed.received - received0, feed.replaced - replaced0
            wall = time.monotonic() - w0
            cores = [(time.process_time() - cpu0[0]) / wall,
                     (sum(map(cpu_s, pids)) - cpu0[1]) / wall]
            delivered = list(delivery)
            drain_end = time.monotonic() + 0.5
            while (left := drain_end - time.monotonic()) > 0:
                link.pump(left)
            reports = []
            for p in procs:
                out, _ = p.communicate(timeout=15)
                reports.append(json.loads(out.strip().splitlines()[-1]))
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.wait()
    return {"ages": ages, "late": late, "taken": taken, "empty": empty, "cores": cores,
            "delivery": delivered,
            "skipped_ticks": skipped_ticks, "received_window": received_w, "replaced": replaced,
            "received": feed.received, "sent": sum(r["sent"] for r in reports),
            "cam_skipped": sum(r["skipped"] for r in reports),
            "cam_lag_p99": max(r["lag_p99"] for r in reports), "period": period}


def detections_zenoh(seconds: float) -> tuple[float, float, int]:
    from armsm.bus.link import DetectionFeed

    uri = hub_uri("flood")
    with open_bus(uri, role="arm") as b:
        b.subscribe("detections", "state")
        feed = DetectionFeed(b)
        cam = subprocess.Popen([sys.executable, __file__, "--camera-side", uri, str(seconds)])
        try:
            got, first, last, sent = 0, None, None, None
            end = time.monotonic() + seconds + 40
            while sent is None and time.monotonic() < end:
                for x in b.poll(0.1):
                    if not isinstance(x, Message):
                        continue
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
    from armsm.bus.link import DetectionFeed

    body = detection_body()
    with open_bus("inproc://det", role="camera") as cam, open_bus("inproc://det") as arm:
        feed = DetectionFeed(arm)
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            cam.publish("detections", body)
            feed.update()
            n += len(feed.take())
        return n / (time.perf_counter() - t0)


# -- helpers -------------------------------------------------------------------------------------
def callback_to_cmd(x: dict) -> list[float]:
    return [a - b for a, b in zip(x["lat"], x["rx"])]


def hub_uri(cell: str) -> str:
    """The default topology's URI on a free loopback port (every process opens the same)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"zenoh://{cell}{port}?hub=tcp/127.0.0.1:{port}"


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))] if s else float("nan")


def report(name: str, xs: list[float]) -> None:
    ms = sorted(x * 1e3 for x in xs)
    p = [pct(ms, q) for q in (0.5, 0.9, 0.99)]
    print(f"  {name:<26} n={len(ms):4d}  median {p[0]:7.3f} ms  p90 {p[1]:7.3f} ms  "
          f"p99 {p[2]:7.3f} ms  max {ms[-1]:7.3f} ms  mean {statistics.fmean(ms):7.3f} ms")


def span(xs: list[float], fmt: str = "{:.2f}") -> str:
    lo, hi = min(xs), max(xs)
    return fmt.format(lo) if fmt.format(lo) == fmt.format(hi) else \
        f"{fmt.format(lo)}–{fmt.format(hi)}"


def loadavg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "?"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="interleaved runs of each case")
    ap.add_argument("--cycles", type=int, default=200, help="semaphore cycles per run")
    ap.add_argument("--listeners", type=int, default=8, help="extra listener processes")
    ap.add_argument("--listener", choices=("echo", "poll"), default="echo",
                    help="listener kind: armsm bus echo, or a process that polls")
    ap.add_argument("--listener-priority", choices=("idle", "low", "normal"), default="idle",
                    help="the listeners' CPU priority (armsm bus echo --priority; default "
                         "idle, echo's own default; normal: they compete with the arm)")
    ap.add_argument("--gap-ms", type=float, default=0.0, metavar="MS",
                    help="wait this long after the arm paused before the next green (a "
                         "diagnostic; default: back to back)")
    ap.add_argument("--cameras", type=int, default=8, help="camera processes at --fps")
    ap.add_argument("--seconds", type=float, default=5.0, help="per run of the paced cameras")
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--flood-seconds", type=float, default=3.0,
                    help="the flood (messages per second) test")
    ap.add_argument("--skip", default="", help="comma-separated: latency,paced,flood")
    ap.add_argument("--arm-side", metavar="URI", help=argparse.SUPPRESS)
    ap.add_argument("--listener-side", metavar="URI", help=argparse.SUPPRESS)
    ap.add_argument("--camera-side", nargs=2, help=argparse.SUPPRESS)
    ap.add_argument("--paced-camera-side", nargs=4, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.arm_side:
        return arm_side(args.arm_side)
    if args.listener_side:
        return listener_side(args.listener_side)
    if args.camera_side:
        return camera_side(args.camera_side[0], float(args.camera_side[1]))
    if args.paced_camera_side:
        uri, body_file, fps, phase = args.paced_camera_side
        return paced_camera_side(uri, body_file, float(fps), float(phase))
    skip = set(filter(None, args.skip.split(",")))
    t_start = time.monotonic()
    cpus = len(os.sched_getaffinity(0))
    print(f"machine: {cpus} CPUs usable (os.cpu_count() {os.cpu_count()}), Python "
          f"{sys.version.split()[0]}, load average {loadavg()} at the start")

    if "latency" not in skip:
        print("semaphore green -> first arm command (arm.move_to), target p99 <= 5 ms on "
              "loopback:")
        report("in-process (one thread)", latency_inproc(args.cycles))
        cases = [0, args.listeners] if args.listeners else [0]
        res: dict[int, list[dict]] = {n: [] for n in cases}
        for r in range(args.runs):
            for n in cases if r % 2 == 0 else cases[::-1]:
                x = latency_zenoh(args.cycles, n, args.listener, args.listener_priority,
                                  args.gap_ms / 1e3)
                res[n].append(x)
                recv = (f"; each listener received {span(x['received'], '{:.0f}')} messages"
                        if n else "")
                kind = f"{args.listener}, priority {args.listener_priority}"
                print(f"  run {r + 1}, {n} extra listeners ({kind}): "
                      f"p50 {pct(x['lat'], 0.5) * 1e3:.3f} ms, p99 {pct(x['lat'], 0.99) * 1e3:.3f}"
                      f" ms, max {max(x['lat']) * 1e3:.3f} ms (to the arm's zenoh callback "
                      f"p50 {pct(x['rx'], 0.5) * 1e3:.3f} ms, p99 {pct(x['rx'], 0.99) * 1e3:.3f}"
                      f" ms; the carrier's publish() p50 {pct(x['put'], 0.5) * 1e3:.3f}, p99 "
                      f"{pct(x['put'], 0.99) * 1e3:.3f} ms); "
                      f"CPU cores in use during the cycles ({x['wall']:.1f} s): arm "
                      f"{x['cores'][0]:.2f}, "
                      f"listeners {x['cores'][1]:.2f}, carrier {x['cores'][2]:.2f}{recv}")
        for n in cases:
            xs = res[n]
            p99s = [pct(x["lat"], 0.99) * 1e3 for x in xs]
            print(f"  zenoh, arm + carrier + {n} listeners: to the arm's zenoh callback p50 "
                  f"{span([pct(x['rx'], 0.5) * 1e3 for x in xs], '{:.2f}')} ms, p99 "
                  f"{span([pct(x['rx'], 0.99) * 1e3 for x in xs], '{:.2f}')} ms; callback -> "
                  f"arm command p50 {span([pct(callback_to_cmd(x), 0.5) * 1e3 for x in xs])} "
                  f"ms, p99 {span([pct(callback_to_cmd(x), 0.99) * 1e3 for x in xs])} ms")
            print(f"  zenoh, arm + carrier + {n} listeners: p50 "
                  f"{span([pct(x['lat'], 0.5) * 1e3 for x in xs], '{:.2f}')} ms, p99 "
                  f"{span(p99s, '{:.2f}')} ms, max "
                  f"{span([max(x['lat']) * 1e3 for x in xs], '{:.1f}')} ms over {len(xs)} runs "
                  f"of {args.cycles} cycles; cycles over 5 ms: "
                  f"{span([sum(v > 5e-3 for v in x['lat']) for x in xs], '{:.0f}')} per run  "
                  f"[p99 <= 5 ms: met in {sum(p <= 5 for p in p99s)} of {len(p99s)} runs]")

    if "paced" not in skip and args.cameras:
        body = detection_body()
        with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
            json.dump(body, f)
        try:
            print(f"detections at {args.fps:g} fps per camera ({len(json.dumps(body))} B body), "
                  f"the arm side takes every {1e3 / args.fps:.1f} ms, {args.seconds:g} s per run "
                  f"[no observation older than 2 frame periods, {2e3 / args.fps:.1f} ms]:")
            cases = [1, args.cameras] if args.cameras != 1 else [1]
            res2: dict[int, list[dict]] = {n: [] for n in cases}
            for r in range(args.runs):
                for n in cases if r % 2 == 0 else cases[::-1]:
                    x = detections_paced(n, args.seconds, args.fps, f.name, seed=100 * r + n)
                    res2[n].append(x)
                    a = x["ages"]
                    old = sum(v > 2 * x["period"] for v in a)
                    print(f"  run {r + 1}, {n} camera(s): age p50 {pct(a, 0.5) * 1e3:.1f} ms, "
                          f"p99 {pct(a, 0.99) * 1e3:.1f} ms, max {max(a) * 1e3:.1f} ms; "
                          f"{old} of {len(a)} older than 2 periods; replaced "
                          f"{x['replaced']} of {x['received_window']} received in the window; "
                          f"received {x['received']} of {x['sent']} sent; takes late p99 "
                          f"{pct(x['late'], 0.99) * 1e3:.1f} ms, max {max(x['late']) * 1e3:.1f}"
                          f" ms, {x['empty']} empty, {x['skipped_ticks']} ticks skipped; "
                          f"capture -> feed p50 {pct(x['delivery'], 0.5) * 1e3:.1f} ms, p99 "
                          f"{pct(x['delivery'], 0.99) * 1e3:.1f} ms; cameras: "
                          f"{x['cam_skipped']} frames skipped, lag p99 "
                          f"{x['cam_lag_p99'] * 1e3:.1f} ms; CPU cores: arm side "
                          f"{x['cores'][0]:.2f}, cameras {x['cores'][1]:.2f}")
            for n in cases:
                xs = res2[n]
                olds = [sum(v > 2 * x["period"] for v in x["ages"]) for x in xs]
                print(f"  zenoh, {n} camera(s) -> arm: age p50 "
                      f"{span([pct(x['ages'], 0.5) * 1e3 for x in xs], '{:.1f}')} ms, p99 "
                      f"{span([pct(x['ages'], 0.99) * 1e3 for x in xs], '{:.1f}')} ms, max "
                      f"{span([max(x['ages']) * 1e3 for x in xs], '{:.1f}')} ms; older than 2 "
                      f"periods {span([o / len(x['ages']) * 100 for o, x in zip(olds, xs)])} % "
                      f"({span(olds, '{:.0f}')} of "
                      f"{span([len(x['ages']) for x in xs], '{:.0f}')}); replaced "
                      f"{span([x['replaced'] / x['received_window'] * 100 for x in xs], '{:.1f}')}"
                      f" % of received; received "
                      f"{span([x['received'] / x['sent'] * 100 for x in xs], '{:.2f}')} % of sent"
                      f" ({len(xs)} runs)  [none older: met in "
                      f"{sum(not o for o in olds)} of {len(olds)} runs]")
        finally:
            os.unlink(f.name)

    if "flood" not in skip:
        body = detection_body()
        print(f"detections flood ({len(body['tags'])} tags, {len(body['located']['bricks'])} "
              f"bricks located, {len(json.dumps(body))} B body), {args.flood_seconds:g} s:")
        print(f"  in-process                 {detections_inproc(args.flood_seconds):9.0f} msg/s")
        sent, got, n = detections_zenoh(args.flood_seconds)
        print(f"  zenoh, two processes       published {sent:9.0f} msg/s, received {got:9.0f} "
              f"msg/s ({n} of {round(sent * args.flood_seconds)} received)")
    print(f"took {time.monotonic() - t_start:.0f} s; load average {loadavg()} at the end")


if __name__ == "__main__":
    main()
