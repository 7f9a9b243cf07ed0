"""The live view (``armsm.view``): the model shared between threads, the aiohttp server and its
page protocol against a real machine run, the controls' trust rules, a bus cell watched
through the in-process bus, the diagram pictures, and track's annotated frames. The page in a
real browser is tests/test_view_browser.py."""

from __future__ import annotations

import asyncio
import json
import shutil
import time
from types import SimpleNamespace

import numpy as np
import pytest

from armsm.run import run
from armsm.view import parse_listen, serve_machine
from armsm.view.client import ViewClient
from armsm.view.model import ViewModel
from armsm.view.server import is_loopback
from tests.helpers import inproc_cell, invoke

aiohttp = pytest.importorskip("aiohttp")
needs_dot = pytest.mark.skipif(shutil.which("dot") is None, reason="Graphviz's dot missing")


def sim_pick():
    from armsm.pick import PickAndPlace
    from armsm.sim import BUNDLED_SCENE, calibrate_world
    from hal.simworld import world_from_file

    world = world_from_file(BUNDLED_SCENE)
    return world, PickAndPlace(world.arm, calibrate_world(world), clock=world.arm.clock)


def http(method: str, url: str, body: dict | None = None, headers: dict | None = None):
    async def go():
        async with aiohttp.ClientSession() as s, s.request(
                method, url, headers=headers,
                data=None if body is None else json.dumps(body)) as r:
            return r.status, await r.read()

    return asyncio.run(go())


# -- the model ---------------------------------------------------------------------------------
def test_events_are_numbered_and_a_late_page_gets_those_kept():
    m = ViewModel("pick", events_kept=3)
    for i in range(5):
        m.add_event({"i": i})
    snap = m.snapshot()
    assert [e["i"] for e in snap["events"]] == [2, 3, 4]
    assert snap["events_from"] == 2 and snap["events_total"] == 5
    assert [e["i"] for e in m.snapshot(events_since=4)["events"]] == [4]
    assert m.snapshot(events_since=5)["events"] == []


def test_no_frame_is_wanted_while_no_page_watches_and_then_at_the_bounded_rate():
    m = ViewModel("pick", max_fps=5.0)
    assert not m.wants_frame()
    m.viewers = 1
    assert m.wants_frame()
    m.put_frame(np.zeros((4, 4, 3), np.uint8))
    assert not m.wants_frame()  # one period (0.2 s) has not passed
    time.sleep(0.21)
    assert m.wants_frame()


def test_a_patch_that_changes_nothing_wakes_nobody():
    m = ViewModel("pick")
    calls = []
    m.listen(lambda: calls.append(1))
    m.patch(state="waiting")
    m.patch(state="waiting")
    assert len(calls) == 1


@pytest.mark.parametrize("text, want", [("8080", ("127.0.0.1", 8080)),
                                        ("0.0.0.0:9000", ("0.0.0.0", 9000)),
                                        ("[::1]:81", ("::1", 81)), ("0", ("127.0.0.1", 0))])
def test_listen_addresses(text, want):
    assert parse_listen(text) == want


@pytest.mark.parametrize("text", ["http", "host:", "70000", "1.2.3.4:-1"])
def test_bad_listen_addresses_are_refused_by_name(text):
    with pytest.raises(ValueError, match="view address"):
        parse_listen(text)


def test_loopback_addresses():
    assert all(is_loopback(h) for h in ("127.0.0.1", "127.8.0.1", "::1", "::ffff:127.0.0.1"))
    assert not any(is_loopback(h) for h in ("10.0.0.2", "192.168.1.5", "::ffff:10.0.0.1", "",
                                            None, "example.com"))


# -- a machine run, watched ----------------------------------------------------------------------
def test_nothing_is_encoded_while_no_page_watches():
    world, machine = sim_pick()
    view = serve_machine(machine, "127.0.0.1:0")
    try:
        machine.semaphore("green")
        result = run(machine, world.camera, until="cycle", on_step=view.on_step)
        assert result.ok and result.placed == 3
        assert view.model.frame_seq == 0 and view.server.frames_encoded == 0
        # the status still followed the run: a page opening now sees where it ended
        status, body = http("GET", view.url + "api/status")
        snap = json.loads(body)
        assert status == 200 and snap["status"]["state"] == "waiting"
        assert snap["status"]["placed"] == 3
        assert "homing" in snap["status"]["path"] and snap["events_total"] > 20
    finally:
        view.close()


@pytest.mark.slow
def test_a_page_follows_the_run_and_gets_annotated_frames_at_the_bounded_rate():
    world, machine = sim_pick()
    view = serve_machine(machine, "127.0.0.1:0", max_fps=10.0)
    page = ViewClient(view.url)
    try:
        time.sleep(0.2)
        machine.semaphore("green")
        t0 = time.monotonic()
        result = run(machine, world.camera, until="cycle", speed=6.0, on_step=view.on_step)
        wall = time.monotonic() - t0
        time.sleep(0.3)
    finally:
        page.close()
        view.close()
    assert result.ok
    states = [s["status"]["state"] for s in page.statuses]
    assert states[0] == "waiting" and "executing_move" in states and states[-1] == "waiting"
    last = page.statuses[-1]["status"]
    assert last["placed"] == 3 and last["plan"] and last["pose"] is not None
    # every event reached the page once, in order
    events = [e for s in page.statuses for e in s["events"]]
    assert [e["time"] for e in events] == [e.as_dict()["time"] for e in machine.log.events]
    # frames: JPEGs, no more than the bound allows over the run (plus one), and some arrived
    assert page.frames and all(f[:2] == b"\xff\xd8" for f in page.frames)
    assert len(page.frames) <= 10.0 * wall + 2
    import cv2

    img = cv2.imdecode(np.frombuffer(page.frames[-1], np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (480, 640, 3)


def test_controls_from_loopback_are_applied_on_the_machines_thread():
    world, machine = sim_pick()
    view = serve_machine(machine, "127.0.0.1:0")
    try:
        status, body = http("POST", view.url + "api/control", {"action": "green"},
                            {"Content-Type": "application/json"})
        assert status == 200, body
        assert machine.state == "waiting"  # not from the server's thread
        view.on_step(machine, None)
        assert machine.state == "perceiving" and machine.light == "green"
        status, _ = http("POST", view.url + "api/control", {"action": "stop"},
                         {"Content-Type": "application/json"})
        view.on_step(machine, None)
        assert status == 200 and machine.state == "stopped"
    finally:
        view.close()


@pytest.mark.parametrize("headers, body, code", [
    ({"Content-Type": "application/json", "Origin": "http://evil.example"},
     {"action": "green"}, 403),
    ({"Content-Type": "application/x-www-form-urlencoded"}, {"action": "green"}, 415),
    ({"Content-Type": "application/json"}, {"action": "dance"}, 400),
    ({"Content-Type": "application/json"}, {"colour": "green"}, 400),
])
def test_controls_refused_from_another_site_or_malformed(headers, body, code):
    world, machine = sim_pick()
    view = serve_machine(machine, "127.0.0.1:0")
    try:
        status, _ = http("POST", view.url + "api/control", body, headers)
        view.on_step(machine, None)
        assert status == code and machine.state == "waiting"
    finally:
        view.close()


def test_controls_from_another_machine_need_the_token():
    """The view on every interface: a request from a non-loopback address of this machine is
    refused without the token and taken with it."""
    import socket

    try:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.connect(("10.255.255.255", 1))  # no packet is sent: picks the outgoing interface
        own = s.getsockname()[0]
        s.close()
    except OSError:
        pytest.skip("no non-loopback interface")
    if is_loopback(own):
        pytest.skip("no non-loopback interface")
    world, machine = sim_pick()
    view = serve_machine(machine, "0.0.0.0:0")
    try:
        assert view.token
        url = f"http://{own}:{view.server.port}/api/control"
        json_type = {"Content-Type": "application/json"}
        status, _ = http("POST", url, {"action": "green"}, json_type)
        view.on_step(machine, None)
        assert status == 403 and machine.state == "waiting"
        status, _ = http("POST", url, {"action": "green"},
                         {**json_type, "X-Armsm-Token": "wrong"})
        assert status == 403
        status, _ = http("POST", url, {"action": "green"},
                         {**json_type, "X-Armsm-Token": view.token})
        view.on_step(machine, None)
        assert status == 200 and machine.state == "perceiving"
    finally:
        view.close()


def test_a_busy_port_is_a_clear_error():
    world, machine = sim_pick()
    first = serve_machine(machine, "127.0.0.1:0")
    try:
        r = invoke("pick", "--go", "--view", f"127.0.0.1:{first.server.port}")
        assert r.exit_code != 0 and "cannot serve the view" in r.output
        assert "Traceback" not in r.output
    finally:
        first.close()


# -- a bus cell ----------------------------------------------------------------------------------
def test_a_cell_view_shows_the_arms_state_and_its_green_reaches_the_arm():
    from armsm.bus import open_bus
    from armsm.view.watch import CellWatcher
    from tests.helpers import drive, sim_arm

    uri = inproc_cell("view")
    world, machine, link = sim_arm(uri, empty=False)
    model = ViewModel("cell")
    with open_bus(uri, role="operator") as b:
        watcher = CellWatcher(b, model, recall_s=0.1)
        link.pump()
        watcher.pump()
        assert model.status["machine"] == "pick" and model.status["state"] == "waiting"
        assert {p["role"] for p in model.status["presence"]} >= {"arm"}
        watcher.request("green")
        watcher.pump()
        drive(world, machine, link, until=lambda: machine.state != "waiting", max_time=1.0)
        assert machine.state != "waiting" and machine.light == "green"
        link.flush()
        for _ in range(3):
            watcher.pump(timeout=0.01)
        assert model.status["state"] == machine.state
        assert any(e.get("trigger") == "green" for e in model.events)
    link.bus.close()


# -- pictures ------------------------------------------------------------------------------------
@needs_dot
def test_graph_svg_has_an_id_per_state_and_transition(tmp_path):
    from armsm.pick import PickAndPlace

    out = tmp_path / "pick.svg"
    r = invoke("graph", "pick", "--format", "svg", "--state", "executing_move", "-o", out)
    assert r.exit_code == 0, r.output
    svg = out.read_text()
    for name in PickAndPlace.state_names():
        assert f'id="state:{name}"' in svg
    assert 'id="edge:waiting:green"' in svg and 'id="edge:any:stop"' in svg
    assert "#ff9966" in svg  # the state asked for is highlighted


@needs_dot
def test_graph_png(tmp_path):
    out = tmp_path / "track.png"
    r = invoke("graph", "track", "--format", "png", "-o", out)
    assert r.exit_code == 0, r.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_graph_picture_without_graphviz_says_what_to_install(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path))  # no dot here
    r = invoke("graph", "pick", "--format", "svg", "-o", tmp_path / "x.svg")
    assert r.exit_code != 0 and "apt-get install graphviz" in r.output
    assert not (tmp_path / "x.svg").exists()


def test_track_saves_frames_with_the_tag_the_centring_error_and_the_depth(tmp_path):
    import cv2

    r = invoke("track", "--save-frames", tmp_path, "--max-time", "3")
    frames = sorted(tmp_path.glob("*.png"))
    assert frames, r.output
    outlined = 0
    for path in frames:
        img = cv2.imread(str(path))
        # the centring ring around the image centre (320, 240), yellow (BGR 0, 255, 255)
        ring = img[240, 330]
        assert ring[2] > 200 and ring[1] > 200 and ring[0] < 80, path.name
        green = (img[:, :, 1] > 180) & (img[:, :, 0] < 60) & (img[:, :, 2] < 60)
        outlined += int(green.sum() > 100)  # a tag's outline (GREEN, 0 200 0)
    assert outlined >= len(frames) // 2  # the tag is found in most of the saved frames


# -- the camera preview ----------------------------------------------------------------------
SCENE = "armsm/scenes/table.yaml"


def test_the_preview_finds_the_tags_and_with_a_table_the_bricks_in_mm():
    import hal
    from armsm.pick import PickMachineConfig
    from armsm.view.annotate import camera_overlay
    from armsm.view.preview import Preview
    from calib.table import load_table

    table = load_table("armsm/scenes/table.calibration.yaml")
    machine = Preview(PickMachineConfig(), table)
    cam = hal.open_camera(f"sim://{SCENE}?frames=5")
    result = run(machine, cam, until=None, stop_when_no_frame=True)
    assert result.reason == "no-frame" and machine.frames == 5
    assert machine.summary()["tags"] == [0, 1, 2, 3, 4]
    assert {b.color for b in machine.observation.bricks} == {"red", "white", "black"}
    tag0 = next(t for t in machine.observation.tags if t.id == 0)
    assert (tag0.x_mm, tag0.y_mm) == pytest.approx((150, 150), abs=2.0)
    img = camera_overlay(machine)(np.zeros((480, 640, 3), np.uint8))
    assert img.shape == (480, 640, 3) and img.any()  # labels and rings drawn


def test_the_preview_with_intrinsics_says_how_far_each_tag_is():
    from dataclasses import replace

    import hal
    from armsm.pick import PickMachineConfig
    from armsm.view.preview import Preview

    cfg = PickMachineConfig()
    cfg = replace(cfg, vision=replace(cfg.vision, camera=(600.0, 600.0, 319.5, 239.5),
                                      tag_size_mm=30.0))
    machine = Preview(cfg)
    run(machine, hal.open_camera(f"sim://{SCENE}?frames=2"), until=None,
        stop_when_no_frame=True)
    dets = machine.result.detections
    assert dets and all(d.pose is not None for d in dets)
    # the camera is 600 mm above the table: every tag is at least 550 mm away
    assert all(np.linalg.norm(d.pose.t_mm) > 550 for d in dets)


def test_armsm_view_camera_runs_and_ends_with_the_stream():
    r = invoke("view", "--camera", f"sim://{SCENE}?frames=3", "--listen", "127.0.0.1:0")
    assert r.exit_code == 0, r.output
    assert "view: http://127.0.0.1:" in r.output


@pytest.mark.parametrize("args, message", [
    ([], "give --bus URI"),
    (["--bus", "inproc://x", "--camera", "sim://y"], "give --bus URI"),
    (["--bus", "inproc://x", "--table", "t.yaml"], "go with --camera"),
    (["--camera", f"sim://{SCENE}", "--tag-size", "30"], "together"),
    (["--camera", f"sim://{SCENE}", "--listen", "x:y"], "port must be a number"),
])
def test_armsm_view_usage_errors(args, message):
    r = invoke("view", *args)
    assert r.exit_code == 2 and message in r.output


def test_a_machine_on_a_bus_shows_who_is_present_and_why_it_waits():
    from armsm.bus import open_bus
    from armsm.view.watch import MachineWatcher
    from tests.helpers import sim_arm

    uri = inproc_cell("view-link")
    world, machine, link = sim_arm(uri, empty=False, require=("carrier",))
    model = ViewModel("pick")
    watcher = MachineWatcher(machine, model)
    watcher.attach(link)
    with open_bus(uri, role="operator") as op:
        op.announce()
        op.publish("semaphore", {"color": "green", "reason": "test"})
        link.pump()
        watcher.on_step(machine, None)
        roles = {p["role"] for p in model.status["presence"]}
        assert "operator" in roles
        assert model.status["semaphore"] == link.applied
        assert "carrier" in model.status["why"]  # green, but a required peer is missing
    link.bus.close()


def test_a_watched_machine_looks_only_at_the_servers_tick_or_a_logged_event(monkeypatch):
    """Between two ticks of the server (``ViewModel.due``) a watched machine's quiet frame does
    what an unwatched one does: no clock read, no status, pose or frame. A tick makes the next
    step look once (and hand over a frame when one is wanted); a logged event always does."""
    import armsm.view.watch as watch

    world, machine = sim_pick()
    model = ViewModel("pick")
    watcher = watch.MachineWatcher(machine, model)
    reads = []

    class Clock:
        @staticmethod
        def monotonic():
            reads.append(1)
            return time.monotonic()

        perf_counter = staticmethod(time.perf_counter)

    monkeypatch.setattr(watch, "time", Clock)
    model.viewers = 1  # a page watches
    frame = SimpleNamespace(image=np.zeros((48, 64, 3), np.uint8))  # a camera's frame
    watcher.on_step(machine, frame)  # the first step looks (nothing seen yet)
    looked, frames = len(reads), model.frame_seq
    version = model.version
    for _ in range(20):
        watcher.on_step(machine, frame)
    assert len(reads) == looked and model.version == version and model.frame_seq == frames
    time.sleep(model.period_s)
    model.due = True  # the server's tick
    watcher.on_step(machine, frame)
    assert len(reads) > looked and not model.due
    assert model.frame_seq == frames + 1  # a frame was due: handed over
    looked = len(reads)
    watcher.on_step(machine, frame)
    assert len(reads) == looked  # the tick was used up
    machine.semaphore("green")  # a logged decision
    watcher.on_step(machine, frame)
    assert len(reads) > looked and model.events_total > 0
