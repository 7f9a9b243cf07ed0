"""The zenoh bus across processes on loopback: the arm and the carrier each in their own process
and zenoh session (``python -m cli.main``), ports chosen free at test time, every process killed
at the end. Skipped when eclipse-zenoh is not installed."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

pytest.importorskip("zenoh", reason="eclipse-zenoh is not installed (pip install armsm[zenoh])")
# several processes each: the quick subset leaves them out, and they run one at a time (one
# xdist group), so that their timing does not depend on what else the machine runs meanwhile
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("zenoh-processes")]

from armsm.bus import Message, open_bus  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def cell():
    """(arm URI, peer URI) of a fresh cell whose hub is a free loopback port (the default
    topology; both URIs are the same)."""
    port = free_port()
    uri = f"zenoh://t{port}?hub=tcp/127.0.0.1:{port}"
    return uri, uri


@pytest.fixture
def procs():
    started: list[subprocess.Popen] = []

    def start(*args: str) -> subprocess.Popen:
        p = subprocess.Popen([sys.executable, "-m", "cli.main", *args], cwd=ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env={**os.environ, "PYTHONPATH": str(ROOT)})
        started.append(p)
        return p

    yield start
    for p in started:
        if p.poll() is None:
            p.kill()
        p.communicate(timeout=10)


def last_json(p: subprocess.Popen, timeout: float) -> dict:
    out, err = p.communicate(timeout=timeout)
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    assert lines, f"exit {p.returncode}; stderr:\n{err[-3000:]}"
    return json.loads(lines[-1])


def test_two_sessions_in_one_process_see_each_other(cell):
    arm_uri, peer_uri = cell
    with open_bus(arm_uri, role="arm") as a, open_bus(peer_uri, role="carrier") as c:
        a.subscribe("semaphore")
        a.watch_presence()
        c.announce()
        deadline, seen = time.monotonic() + 10, []

        def both() -> bool:  # liveliness and puts are separate channels: either may come first
            return (any(isinstance(x, Message) for x in seen)
                    and any(getattr(x, "role", None) == "carrier" for x in seen))

        while time.monotonic() < deadline and not both():
            if not any(isinstance(x, Message) for x in seen):
                c.publish("semaphore", {"color": "green"})
            seen += a.poll(0.2)
        assert any(getattr(x, "role", None) == "carrier" for x in seen)
        msgs = [x for x in seen if isinstance(x, Message)]
        assert msgs[0].body == {"color": "green"} and msgs[0].sender == c.sender


def test_control_topics_wait_for_room_and_detections_may_drop(cell):
    """zenoh drops by default when its queue is full: the semaphore, commands, events and
    state must not be, detections may (only the newest frame matters). The publishers are
    declared so, and under a flood of detections every control message arrives, in order (on
    loopback the queue fills only now and then — the benchmark loses ~1 detection in 13 000 —
    so the declared QoS is what this test can hold to)."""
    import zenoh

    arm_uri, peer_uri = cell
    with open_bus(arm_uri, role="arm") as a, open_bus(peer_uri, role="camera") as c:
        a.subscribe("semaphore", "detections")
        a.watch_presence()
        c.announce()
        end = time.monotonic() + 10
        while not any(getattr(x, "role", "") == "camera" for x in a.poll(0.1)):
            assert time.monotonic() < end, "no peer"
        big = {"tags": [{"id": i, "center": [1.0, 2.0], "corners": [[0.0, 0.0]] * 4}
                        for i in range(200)]}  # ~20 kB a message
        sent = []
        for i in range(1000):
            c.publish("detections", big)
            if i % 50 == 0:
                sent.append(c.publish("semaphore", {"color": "green", "reason": str(i)}))
        got, end = [], time.monotonic() + 20
        while len(got) < len(sent) and time.monotonic() < end:
            got += [x.seq for x in a.poll(0.2) if getattr(x, "topic", "") == "semaphore"]
        assert got == sent
        pubs = c._pubs
        assert pubs["semaphore"].congestion_control == zenoh.CongestionControl.BLOCK
        assert pubs["semaphore"].priority == zenoh.Priority.INTERACTIVE_HIGH
        assert pubs["detections"].congestion_control == zenoh.CongestionControl.DROP


@pytest.mark.parametrize("order", [("arm", "carrier", "echo"), ("carrier", "echo", "arm"),
                                   ("echo", "carrier", "arm")])
def test_the_readmes_simulated_cell_in_any_start_order(cell, procs, order):
    """The README's first example (the arm on the simulator with an empty table, the carrier
    delivering the bricks, an echo of the events), started in the order given a second apart:
    the carrier delivers and leaves, the arm places the three bricks on their tags."""
    uri, _ = cell
    args = {"arm": ("pick", "--bus", uri, "--empty-table", "--require", "carrier", "--speed",
                    "20", "--max-time", "600"),
            "carrier": ("carrier", "--bus", uri, "--wait-arm", "30", "--max-time", "60"),
            "echo": ("bus", "echo", "events", "--bus", uri, "--timeout", "60")}
    started = {}
    for role in order:
        started[role] = procs(*args[role])
        time.sleep(1.0)
    carrier = last_json(started["carrier"], 70)
    summary = last_json(started["arm"], 20)
    assert carrier["phase"] == "gone", carrier
    assert summary["placed"] == 3 and summary["bricks_on_their_tags"] == 3, summary


def test_killed_carrier_pauses_the_arm_after_its_motion_and_a_new_one_resumes(cell, procs):
    arm_uri, peer_uri = cell
    arm = procs("pick", "--bus", arm_uri, "--empty-table", "--speed", "2", "--max-time", "600")
    events: list[dict] = []
    with open_bus(peer_uri, role="test") as watch:
        watch.subscribe("events")

        def wait_for(pred, timeout):
            end = time.monotonic() + timeout
            while time.monotonic() < end:
                for x in watch.poll(0.1):
                    if isinstance(x, Message):
                        events.append(x.body)
                        if pred(x.body):
                            return x.body
                assert arm.poll() is None, arm.communicate()[1][-3000:]
            raise AssertionError(f"timed out; events: {[e.get('trigger') for e in events]}")

        car = procs("carrier", "--bus", peer_uri, "--wait-arm", "20")
        wait_for(lambda e: e.get("trigger") == "next_grip", 30)  # mid-plan
        car.send_signal(signal.SIGKILL)
        lost = wait_for(lambda e: e.get("trigger") == "presence-lost", 10)
        pause = wait_for(lambda e: e.get("trigger") == "pause", 10)
        assert "carrier" in lost["reason"] and "gone" in lost["reason"]
        assert pause["from"].startswith("executing") and pause["to"] == "paused"
        assert not any(e.get("trigger") == "fault" for e in events)
        car2 = procs("carrier", "--bus", peer_uri, "--wait-arm", "20", "--max-time", "40")
        assert last_json(car2, 45)["phase"] == "gone"
    summary = last_json(arm, 20)
    assert summary["placed"] == 3 and summary["bricks_on_their_tags"] == 3, summary


def _table_file(path: Path) -> Path:
    """A table calibration of the recorded table fixture (the camera process's)."""
    from calib.table import save_table
    from tests.helpers import recorded_table_calibration

    save_table(path, recorded_table_calibration())
    return path


class Watch:
    """The test's own session: collects events, fails fast when a process died."""

    def __init__(self, uri: str, *alive: subprocess.Popen) -> None:
        self.bus = open_bus(uri, role="operator")  # present as one: its green is taken
        self.bus.announce()
        self.bus.subscribe("events", "semaphore")
        self.alive, self.events, self.colours = list(alive), [], []

    def wait_for(self, pred, timeout):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for x in self.bus.poll(0.1):
                if isinstance(x, Message) and x.topic == "events":
                    self.events.append(x.body)
                    if pred(x.body):
                        return x.body
                elif isinstance(x, Message):
                    self.colours.append(x.body.get("color"))
            for p in self.alive:
                assert p.poll() is None, p.communicate()[1][-3000:]
        raise AssertionError(f"timed out; events: {[e.get('trigger') for e in self.events]}")


def test_camera_process_feeds_an_arm_process_and_its_death_pauses_it(cell, procs, tmp_path):
    """Three sessions: a camera process (recorded table, its own calibration) publishing
    located observations, an arm process with no camera (fake arm, ``--perception bus``) and
    the test as the operator. The camera is killed mid-plan: the arm pauses after its motion;
    a new camera process resumes it."""
    arm_uri, peer_uri = cell
    table = _table_file(tmp_path / "table.yaml")
    camera = ("camera", "--bus", peer_uri, "--camera",
              f"recorded://{ROOT / 'fixtures/recorded/table'}?loop=1", "--table", str(table))
    arm = procs("pick", "--bus", arm_uri, "--hal", "fake://", "--perception", "bus",
                "--speed", "4", "--max-time", "600", "--log", str(tmp_path / "arm.jsonl"))
    cam = procs(*camera)
    watch = Watch(peer_uri, arm)
    try:
        end = time.monotonic() + 20
        while not any(e.get("trigger") == "green" for e in watch.events):
            assert time.monotonic() < end, "the arm never started"
            watch.bus.publish("semaphore", {"color": "green", "reason": "operator"})
            try:
                watch.wait_for(lambda e: e.get("trigger") == "green", 0.5)
            except AssertionError:
                pass
        plan = watch.wait_for(lambda e: e.get("trigger") == "plan", 20)
        assert len(plan["data"]["bricks"]) == 3 and not plan["data"]["plan"]["skipped"]
        watch.wait_for(lambda e: e.get("trigger") == "next_grip", 30)
        cam.send_signal(signal.SIGKILL)
        lost = watch.wait_for(lambda e: e.get("trigger") == "presence-lost", 10)
        pause = watch.wait_for(lambda e: e.get("trigger") == "pause", 20)
        assert "camera" in lost["reason"] and "gone" in lost["reason"]
        assert pause["from"].startswith("executing") and pause["to"] == "paused"
        procs(*camera)
        watch.wait_for(lambda e: e.get("trigger") == "presence-back", 20)
    finally:
        watch.bus.close()
    summary = last_json(arm, 60)
    assert summary["placed"] == 3 and summary["state"] == "waiting", summary
    log = [json.loads(ln) for ln in (tmp_path / "arm.jsonl").read_text().splitlines()]
    assert not any(e["trigger"] == "fault" for e in log)


def test_killed_arm_makes_the_carrier_turn_red_and_give_up(cell, procs):
    arm_uri, peer_uri = cell
    arm = procs("pick", "--bus", arm_uri, "--empty-table", "--speed", "2", "--max-time", "600")
    car = procs("carrier", "--bus", peer_uri, "--wait-arm", "8", "--max-time", "300")
    watch = Watch(peer_uri, arm, car)
    try:
        watch.wait_for(lambda e: e.get("trigger") == "next_grip", 30)
        arm.send_signal(signal.SIGKILL)
        arm.communicate(timeout=10)
        watch.alive = [car]
        t0 = time.monotonic()
        out, err = car.communicate(timeout=40)
        watch.bus.poll(0.2)
    finally:
        watch.bus.close()
    assert car.returncode == 1
    result = json.loads([ln for ln in out.splitlines() if ln.startswith("{")][-1])
    assert result["phase"] == "failed" and "gone while green" in result["reason"], result
    assert "no arm back in 8 s" in result["reason"]
    assert time.monotonic() - t0 < 25  # the arm's absence, not the 300 s job timeout
    assert "arm-lost (arm " in err


# -- topology: any start order, any process killed, one cell ----------------------------------
ROLES = ("echo", "camera", "arm", "carrier")


def node(uri: str, role: str, seconds: float) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(ROOT / "tests" / "busnode.py"), uri, role,
                             str(seconds)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def reports(p: subprocess.Popen) -> list[dict]:
    """The reports of a finished node (see ``tests/busnode.py``)."""
    out, err = p.communicate(timeout=30)
    lines = [json.loads(x) for x in out.splitlines() if x.startswith("{")]
    assert lines, f"exit {p.returncode}: {err[-2000:]}"
    return lines


def last_heard(p: subprocess.Popen) -> tuple[str, set[str]]:
    """(sender, the senders it heard in its last second) of a finished node."""
    last = reports(p)[-1]
    return last["sender"], set(last["heard"])


def test_every_start_order_forms_one_cell():
    """All 24 orders of four processes, each order on its own cell (eight cells at a time),
    started 0.3 s apart with the default topology: 2 s after the last of a cell's processes
    is up (its first report), every one of them hears every other."""
    import itertools

    orders = list(itertools.permutations(ROLES))
    split = []
    for batch in range(0, len(orders), 8):
        split += _start_in_order(orders[batch:batch + 8])
    assert not split, "cells split:\n" + "\n".join(split)


def _start_in_order(orders) -> list[str]:
    cells = []
    for order in orders:  # one cell per order
        port = free_port()
        cells.append((f"zenoh://o{port}?hub=tcp/127.0.0.1:{port}", order, []))
    for step in range(len(ROLES)):
        for uri, order, started in cells:
            started.append(node(uri, order[step], 6.0))
        time.sleep(0.3)
    split = []
    for _uri, order, started in cells:
        got = [reports(p) for p in started]
        check = max(r[0]["t"] for r in got) + 2.0
        assert check < min(r[-1]["t"] for r in got), "too slow to start: nothing to check"
        heard = {r[0]["sender"]: set([x for x in r if x["t"] <= check][-1]["heard"])
                 for r in got}
        for sender, others in heard.items():
            if others != set(heard) - {sender}:
                split.append(f"{'/'.join(order)}: {sender} hears {sorted(others)}")
    return split


def test_killing_and_restarting_each_process_in_turn_keeps_one_cell():
    """Four processes; each in turn, the first (the hub's holder) included, is killed with
    SIGKILL and started again: after each restart every process hears every other."""
    port = free_port()
    uri = f"zenoh://k{port}?hub=tcp/127.0.0.1:{port}"
    live = {role: node(uri, role, 60) for role in ROLES}
    time.sleep(1.5)
    try:
        for role in ROLES:
            live[role].kill()
            live[role].communicate(timeout=10)
            live[role] = node(uri, role, 60)
            time.sleep(2.0)
            probe = node(uri, "probe", 1.5)  # a newcomer must join the same cell
            sender, heard = last_heard(probe)
            assert len(heard) == len(ROLES), f"after restarting {role}: {sorted(heard)}"
    finally:
        for p in live.values():
            p.kill()
            p.communicate(timeout=10)


@pytest.mark.timeout(480)  # four batches of six cells, about 30 s each on two cores
def test_seed_scenario_completes_in_every_start_order(tmp_path):
    """The README's three processes and an echo, in all 24 start orders, each order on a cell
    of its own (six cells at a time, each process of a cell started 1.5 s after the one
    before it): in every cell the arm places the three bricks, the carrier leaves, and the echo
    saw the three placements."""
    import itertools

    table = _table_file(tmp_path / "table.yaml")
    orders = list(itertools.permutations(ROLES))
    failed = []
    for batch in range(0, len(orders), 6):
        failed += _seed_scenario(orders[batch:batch + 6], table)
    assert not failed, f"{len(failed)} of 24 orders failed:\n" + "\n".join(failed)


def _seed_scenario(orders, table: Path) -> list[str]:
    recording = f"recorded://{ROOT / 'fixtures/recorded/table'}?loop=1"

    def args(role: str, uri: str) -> list[str]:
        return {"echo": ["bus", "echo", "events", "--bus", uri, "--timeout", "150"],
                "camera": ["camera", "--bus", uri, "--camera", recording, "--table",
                           str(table), "--fps", "3", "--max-time", "120"],
                "arm": ["pick", "--bus", uri, "--hal", "fake://", "--perception", "bus",
                        "--require", "carrier", "--speed", "2", "--max-time", "600"],
                "carrier": ["carrier", "--bus", uri, "--no-deliver", "--wait-arm", "60",
                            "--max-time", "120"]}[role]

    runs = []
    folder = Path(tempfile.mkdtemp(prefix="seed-echo-"))
    for order in orders:
        port = free_port()
        runs.append((order, f"zenoh://s{port}?hub=tcp/127.0.0.1:{port}", {}))
    for step in range(len(ROLES)):
        for k, (order, uri, started) in enumerate(runs):
            role = order[step]
            # the echo (a watcher: idle priority, it may lag while the cell is busy) to a file
            out = open(folder / f"echo{k}.jsonl", "w") if role == "echo" else subprocess.PIPE  # noqa: SIM115
            # nice 19: 32 processes at once yield to the rest of the suite (its timeouts)
            started[role] = subprocess.Popen(
                [sys.executable, "-m", "cli.main", *args(role, uri)], cwd=ROOT,
                stdout=out, stderr=subprocess.PIPE, text=True, preexec_fn=lambda: os.nice(19),
                env={**os.environ, "PYTHONPATH": str(ROOT)})
            if role == "echo":
                out.close()
        time.sleep(1.5)
    failed = []
    try:
        done = []
        for k, (order, _uri, p) in enumerate(runs):
            name = "/".join(order)
            try:
                carrier = last_json(p["carrier"], 150)
                summary = last_json(p["arm"], 30)
            except (AssertionError, subprocess.TimeoutExpired) as exc:
                failed.append(f"{name}: {str(exc)[-400:]}")
                continue
            if carrier.get("phase") != "gone" or not (summary.get("placed") == 3
                                                      and summary.get("ok")):
                failed.append(f"{name}: carrier {carrier}, arm {summary}")
                continue
            p["camera"].kill()
            done.append((k, name))

        def placements(k: int) -> int:
            text = (folder / f"echo{k}.jsonl").read_text()
            return sum('"placed"' in x and '"decision"' in x for x in text.splitlines())

        end = time.monotonic() + 30  # the echoes catch up once the cells are quiet
        while time.monotonic() < end and any(placements(k) < 3 for k, _ in done):
            time.sleep(0.2)
        failed += [f"{name}: the echo saw {placements(k)} placements"
                   for k, name in done if placements(k) != 3]
    finally:
        for _order, _uri, p in runs:
            for q in p.values():
                if q.poll() is None:
                    q.kill()
                q.communicate(timeout=10)
        shutil.rmtree(folder, ignore_errors=True)
    return failed


def test_a_late_echo_prints_who_is_present_and_their_state(cell, procs):
    uri, _ = cell
    arm = procs("pick", "--bus", uri, "--max-time", "60", "--speed", "1")
    end = time.monotonic() + 20
    lines: list[dict] = []
    while time.monotonic() < end and not any(x.get("recalled") for x in lines):
        out = subprocess.run([sys.executable, "-m", "cli.main", "bus", "echo", "--bus", uri,
                              "--timeout", "0.5"], cwd=ROOT, capture_output=True, text=True,
                             timeout=30, env={**os.environ, "PYTHONPATH": str(ROOT)})
        assert out.returncode == 0, out.stderr
        lines = [json.loads(x) for x in out.stdout.splitlines()]
    assert any(x.get("presence") == "arm" and x["alive"] for x in lines), lines
    state = next(x for x in lines if x.get("recalled") and x["topic"] == "state")
    assert state["body"]["state"] == "waiting"
    assert state["body"]["why"] == "waiting for the semaphore (none received yet)"
    assert arm.poll() is None  # still waiting


@pytest.mark.parametrize(("priority", "policy", "nice"), [
    ("idle", os.SCHED_IDLE, 19), ("low", os.SCHED_OTHER, 19), ("normal", os.SCHED_OTHER, 0)])
def test_a_watcher_runs_every_thread_at_its_priority(cell, procs, priority, policy, nice):
    """``armsm bus echo --priority`` (idle by default): every thread of the process, zenoh's
    too, runs with that scheduling policy and nice level, so a watcher yields the CPU to the
    cell's machines on the same computer."""
    uri, _ = cell
    p = procs("bus", "echo", "--bus", uri, "--timeout", "20",
              *(["--priority", priority] if priority != "idle" else []))
    tasks = Path(f"/proc/{p.pid}/task")
    end = time.monotonic() + 15
    while time.monotonic() < end and len(list(tasks.iterdir())) < 3:  # zenoh's threads started
        time.sleep(0.1)
    time.sleep(0.5)
    seen = {}
    for t in tasks.iterdir():
        tid = int(t.name)
        try:
            seen[tid] = (os.sched_getscheduler(tid), os.getpriority(os.PRIO_PROCESS, tid))
        except OSError:  # a thread that ended meanwhile
            pass
    assert len(seen) >= 3, seen
    assert set(seen.values()) == {(policy, nice)}, seen
