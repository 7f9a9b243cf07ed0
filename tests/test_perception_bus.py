"""Perception as a separate process: a camera process locates the table's tags and bricks and
publishes them; an arm process plans from them (``--perception bus``) with no camera and no
table calibration of its own. In-process bus here (the zenoh processes are in
``test_bus_zenoh.py``); the recorded table fixture is the camera and the fake arm the arm."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

import hal
from armsm.bus import encode, open_bus
from armsm.bus.link import DetectionFeed, MachineLink, publish_detections
from armsm.carrier import Carrier, cargo_from_scene
from armsm.perceive import Observation, ObservationError
from armsm.pick import PickAndPlace, PickMachineConfig
from armsm.run import run
from armsm.sim import BUNDLED_SCENE
from calib.table import save_table
from hal.clock import ManualClock
from tests.helpers import TABLE_RECORDING, drive, inproc_cell, recorded_table_calibration, sim_arm

TABLE = TABLE_RECORDING
FPS = 30.0


def cell() -> str:
    return inproc_cell("perceive")


@pytest.fixture(scope="module")
def table():
    return recorded_table_calibration()


@pytest.fixture(scope="module")
def table_file(table, tmp_path_factory):
    path = tmp_path_factory.mktemp("cal") / "table.yaml"
    save_table(path, table)
    return path


def commands(arm):
    return [(c.name, *c.args) for c in arm.commands if c.name not in ("pose", "alarms", "info")]


def camera_perception(table):
    return PickMachineConfig().perception(table)


# -- the observation record ----------------------------------------------------------------------
def test_observation_json_round_trip(table):
    cam = hal.open_camera(f"recorded://{TABLE}")
    p = camera_perception(table)
    obs = [p.observe(cam.read()) for _ in range(3)][-1]
    assert sorted(t.id for t in obs.tags) == [0, 1, 2, 3, 4]
    assert sorted(b.color for b in obs.bricks) == ["black", "red", "white"]
    back = Observation.from_dict(json.loads(json.dumps(obs.as_dict())))
    assert back.size == obs.size == (640, 480) and back.table_z_mm == obs.table_z_mm
    for a, b in zip(obs.tags + obs.bricks, back.tags + back.bricks, strict=True):
        assert (a.kind, a.id, a.color) == (b.kind, b.id, b.color)
        assert math.isclose(a.x_mm, b.x_mm, abs_tol=1e-3)
        assert math.isclose(a.yaw_deg, b.yaw_deg, abs_tol=1e-3)
    for a, b in zip(obs.bricks, back.bricks, strict=True):  # the blob's size (top plane, mm)
        assert 29 < a.length_mm < 33 and 14 < a.width_mm < 18
        assert math.isclose(a.length_mm, b.length_mm, abs_tol=1e-3)


@pytest.mark.parametrize("change, named", [
    (lambda d: d.pop("t"), "t"),
    (lambda d: d.update(size=[640]), "size"),
    (lambda d: d.update(tags="none"), "tags"),
    (lambda d: d["tags"][0].update(id="zero"), "tags[0]: id"),
    (lambda d: d["bricks"][1].update(x_mm=float("inf")), "bricks[1]: x_mm"),
    (lambda d: d["bricks"][0].pop("color"), "bricks[0]: color"),
    (lambda d: d["bricks"][2].update(yaw_deg="east"), "yaw_deg"),
])
def test_malformed_observations_name_the_field(table, change, named):
    cam = hal.open_camera(f"recorded://{TABLE}")
    p = camera_perception(table)
    obs = [p.observe(cam.read()) for _ in range(3)][-1]
    doc = json.loads(json.dumps(obs.as_dict()))
    change(doc)
    with pytest.raises(ObservationError, match=named.replace("[", r"\[").replace("]", r"\]")):
        Observation.from_dict(doc)


# -- the machine fed with observations -----------------------------------------------------------
@pytest.mark.slow
def test_observations_over_the_bus_give_the_same_commands_as_the_camera(table):
    """One machine on the camera, one with no table fed through the bus: same plan, same
    commands, in the same order."""
    clock_a = ManualClock()
    arm_a = hal.open_arm("fake://", clock=clock_a)
    cam_a = hal.open_camera(f"recorded://{TABLE}?loop=1")
    a = PickAndPlace(arm_a, table, clock=clock_a)
    a.semaphore("green")
    assert run(a, cam_a, until="cycle", max_time=120, fps=FPS).ok

    uri = cell()
    clock_b = ManualClock()
    arm_b = hal.open_arm("fake://", clock=clock_b)
    b = PickAndPlace(arm_b, None, clock=clock_b)
    cam_b = hal.open_camera(f"recorded://{TABLE}?loop=1")
    perception = camera_perception(table)
    with open_bus(uri, role="camera") as camera_bus, open_bus(uri, role="arm") as arm_bus:
        feed = DetectionFeed(arm_bus)

        def camera_process(m, _item):
            """One frame published after each step of the arm while it looks (it takes
            observations only while perceiving; perceiving every frame would cost ~20 s)."""
            if m.state in ("waiting", "perceiving"):
                obs = perception.observe(cam_b.read())
                publish_detections(camera_bus, perception.last_result, obs)

        camera_process(b, None)
        b.semaphore("green")
        assert run(b, feed=feed, until="cycle", max_time=120, fps=FPS,
                   on_step=camera_process).ok
    assert a.summary()["placed"] == b.summary()["placed"] == 3
    ca, cb = commands(arm_a), commands(arm_b)  # the bus carries µm and millidegrees
    assert [(c[0], c[-1]) for c in cb] == [(c[0], c[-1]) for c in ca]
    for x, y in zip(ca, cb, strict=True):
        assert np.allclose([v for v in x if isinstance(v, float)],
                           [v for v in y if isinstance(v, float)], atol=2e-3)
    assert feed.received >= b.config.perceive_frames and feed.rejected == 0


def test_a_machine_without_a_table_faults_on_a_camera_frame():
    clock = ManualClock()
    m = PickAndPlace(hal.open_arm("fake://", clock=clock), None, clock=clock)
    m.semaphore("green")
    clock.advance(0.1)
    m.step(hal.open_camera(f"recorded://{TABLE}").read())
    assert m.state in ("fault", "homing", "waiting")
    assert "no table calibration" in m.fault_reason


def test_malformed_observations_are_dropped_by_the_feed(table, caplog):
    with open_bus(cell(), role="arm") as b:
        feed = DetectionFeed(b)
        b._queue.put(("msg", "detections", encode(1, "camera-1", {
            "tags": [], "located": {"t": 0, "table_z_mm": -60, "size": [640, 480],
                                    "tags": [], "bricks": [{"x_mm": 1}]}})))
        b._queue.put(("msg", "detections", encode(2, "camera-1", {
            "tags": [], "located": {"t": 0, "table_z_mm": -60, "size": [640, 480],
                                    "tags": [], "bricks": []}})))
        feed.update()
        assert feed.rejected == 1 and len(feed.take()) == 1 and feed.take() == []


def test_camera_gone_while_executing_pauses_after_the_motion_and_back_resumes(table):
    """The arm requires a camera (as ``armsm pick --perception bus`` does): when the camera
    process disappears it finishes its motion and pauses; a new camera process resumes it."""
    uri = cell()
    clock = ManualClock()
    arm = hal.open_arm("fake://", clock=clock)
    m = PickAndPlace(arm, None, clock=clock)
    abus = open_bus(uri, role="arm")
    link = MachineLink(m, abus, require=["camera"])
    feed = DetectionFeed(abus, link)
    cam = hal.open_camera(f"recorded://{TABLE}?loop=1")
    perception = camera_perception(table)
    op = open_bus(uri, role="operator")
    op.announce()
    cbus = [open_bus(uri, role="camera")]
    cbus[0].announce()

    def camera_process(m, _item):
        """The camera's side, in this process: one frame a step while the arm looks (what
        this test is about is the camera's presence, not its frames)."""
        if cbus[0] is not None and m.state in ("waiting", "perceiving"):
            obs = perception.observe(cam.read())
            publish_detections(cbus[0], perception.last_result, obs)

    def loop(until=None, max_time=6000 / FPS):
        r = run(m, feed=feed, link=link, until=(lambda _m: until()) if until else None,
                max_time=max_time, fps=FPS, on_step=camera_process)
        assert r.reason == ("until" if until else "max-time"), f"still {m.state}"

    op.publish("semaphore", {"color": "green"})
    loop(lambda: m.is_in("executing") and m.index >= 2)
    moving = m.state
    cbus[0].close()
    cbus[0] = None
    loop(lambda: m.state == "paused")
    lost = [e for e in m.log.events if e.trigger == "presence-lost"]
    assert lost and "camera" in lost[0].reason and "gone" in lost[0].reason
    pause = [e for e in m.log.events if e.trigger == "pause"][0]
    assert pause.src == moving and pause.src.startswith("executing")
    loop(max_time=60 / FPS)  # stays paused without a camera
    assert m.state == "paused"
    cbus[0] = open_bus(uri, role="camera")
    cbus[0].announce()
    loop(lambda: m.state == "waiting" and len(m.placed) == 3)
    assert any(e.trigger == "presence-back" for e in m.log.events)
    assert len([c for c in commands(arm) if c[0] == "gripper" and c[1] == "close"]) == 3
    for b in (abus, op, cbus[0]):
        b.close()


# -- the carrier notices the arm going -----------------------------------------------------------
@pytest.mark.slow
def test_carrier_turns_red_when_the_arm_dies_and_fails_when_none_comes_back():
    uri = cell()

    world, m, link = sim_arm(uri)
    cbus = open_bus(uri, role="carrier")
    watch = open_bus(uri, role="operator")
    watch.subscribe("semaphore")
    car = Carrier(cbus, cargo_from_scene(BUNDLED_SCENE), wait_arm_s=10, job_s=600)
    drive(world, m, link, lambda: m.is_in("executing"), [lambda: car.step(0)])
    assert car.phase == "green"
    car.wait_arm_s = 0.3
    link.bus.close()  # the arm process dies
    car.step(0.05)
    assert car.phase == "arm-lost" and "gone while green" in car.reason
    colours = [x.body["color"] for x in watch.poll(0.2) if hasattr(x, "body")]
    assert colours[-1] == "red"
    import time

    end = time.monotonic() + 5
    while car.phase == "arm-lost" and time.monotonic() < end:
        car.step(0.05)
    assert car.phase == "failed" and "no arm back" in car.reason
    for b in (cbus, watch):
        b.close()


@pytest.mark.slow
def test_carrier_delivers_again_to_an_arm_that_restarted():
    uri = cell()

    world, m, link = sim_arm(uri)
    cbus = open_bus(uri, role="carrier")
    car = Carrier(cbus, cargo_from_scene(BUNDLED_SCENE), wait_arm_s=10, job_s=600)
    drive(world, m, link, lambda: m.is_in("executing"), [lambda: car.step(0)])
    link.bus.close()
    car.step(0.05)
    assert car.phase == "arm-lost"
    world2, m2, link2 = sim_arm(uri)  # a fresh arm process: an empty simulated table
    drive(world2, m2, link2, lambda: car.phase in ("leaving", "failed"), [lambda: car.step(0)])
    assert car.phase == "leaving", car.reason
    assert m2.summary()["placed"] == 3 and len(world2.scene.bricks) == 3
    cbus.close()
    link2.bus.close()


# -- the command line ----------------------------------------------------------------------------
def test_cli_camera_publishes_located_observations(table_file):
    from cli.main import cli

    uri = cell()
    with open_bus(uri, role="arm") as arm_bus:
        feed = DetectionFeed(arm_bus)
        res = CliRunner().invoke(cli, ["camera", "--bus", uri, "--camera", f"recorded://{TABLE}",
                                       "--table", str(table_file), "--fps", "1000"])
        assert res.exit_code == 0, res.output
        assert json.loads(res.stdout.strip().splitlines()[-1])["frames"] == 3
        feed.update()
        got = feed.take()
    # latest wins: of one camera's three frames the newest is handed over, with its age
    assert len(got) == 1 and feed.received == 3 and feed.replaced == 2
    assert 0 <= got[0].age_s < 30
    assert sorted(b.color for b in got[-1].bricks) == ["black", "red", "white"]
    assert [t.id for t in got[-1].tags] and got[-1].table_z_mm == pytest.approx(-60.0)


def test_cli_camera_without_a_table_publishes_pixels_only():
    from cli.main import cli

    uri = cell()
    with open_bus(uri, role="arm") as arm_bus:
        feed = DetectionFeed(arm_bus)
        res = CliRunner().invoke(cli, ["camera", "--bus", uri, "--camera", f"recorded://{TABLE}",
                                       "--count", "2", "--fps", "1000"])
        assert res.exit_code == 0, res.output
        body = feed.update()
    assert feed.received == 2 and "located" not in body and len(body["tags"]) == 5
    assert feed.take() == [] and feed.unlocated == 2


def test_a_consumer_of_observations_is_told_once_that_none_come(caplog):
    import logging

    with open_bus(cell(), role="arm") as b:
        feed = DetectionFeed(b)
        feed.take()
        for seq in (1, 2, 3):
            b._queue.put(("msg", "detections", encode(seq, "camera-1", {"tags": []})))
        with caplog.at_level(logging.WARNING, "armsm.bus"):
            feed.update()
        assert caplog.text.count("carry no located objects") == 1 and feed.unlocated == 3


@pytest.mark.parametrize("args, says", [
    (["--perception", "bus", "--hal", "fake://"], "needs --bus"),
    (["--perception", "bus", "--bus", "inproc://x"], "--hal only"),
    (["--perception", "bus", "--bus", "inproc://x", "--hal", "fake://", "--camera",
      "recorded://x"], "--hal only"),
    (["--perception", "bus", "--bus", "inproc://x", "--hal", "fake://", "--save-frames", "d"],
     "no frames here"),
])
def test_cli_pick_perception_bus_usage(args, says):
    from cli.main import cli

    res = CliRunner().invoke(cli, ["pick", *args])
    assert res.exit_code == 2 and says in res.output


@pytest.mark.slow
def test_cli_pick_on_a_fake_arm_with_a_recorded_camera_finishes(table_file):
    """A virtual-clock arm with a camera of its own: the clock moves one frame per loop (it
    used to stand still, so the command never ended)."""
    from cli.main import cli

    res = CliRunner().invoke(cli, ["pick", "--hal", "fake://", "--camera",
                                   f"recorded://{TABLE}?loop=1", "--table", str(table_file),
                                   "--go", "--max-time", "120"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    assert summary["placed"] == 3 and 5 < summary["time_s"] < 120


def test_cli_carrier_no_deliver_takes_no_scene():
    from cli.main import cli

    res = CliRunner().invoke(cli, ["carrier", "--bus", cell(), "--no-deliver", "--scene",
                                   str(BUNDLED_SCENE)])
    assert res.exit_code == 2 and "--no-deliver" in res.output


def test_carrier_counts_the_done_report_of_an_arm_whose_liveliness_went_first():
    """An arm process that ends its cycle exits: its liveliness may be gone before its last
    state arrives. That arm is done, not lost; a different arm's "waiting" would not be."""
    with open_bus(cell(), role="carrier") as b:
        car = Carrier(b, None, wait_arm_s=10)
        q = b._queue.put
        q(("presence", "arm", "arm-A", True))
        q(("msg", "state", encode(1, "arm-A", {"state": "waiting"})))
        assert car.step(0) == "green" and car.reason == "arrived with the bricks"
        q(("msg", "state", encode(2, "arm-A", {"state": "executing_move"})))
        q(("presence", "arm", "arm-A", False))
        assert car.step(0) == "arm-lost"
        q(("presence", "arm", "arm-B", True))
        q(("msg", "state", encode(1, "arm-B", {"state": "waiting"})))
        q(("msg", "state", encode(3, "arm-A", {"state": "waiting"})))
        assert car.step(0) == "leaving" and car.reason == "arm back in waiting"


def test_carrier_does_not_take_a_stale_waiting_for_done():
    with open_bus(cell(), role="carrier") as b:
        car = Carrier(b, None, wait_arm_s=10)
        q = b._queue.put
        q(("presence", "arm", "arm-A", True))
        q(("msg", "state", encode(1, "arm-A", {"state": "waiting"})))
        car.step(0)
        q(("msg", "state", encode(2, "arm-A", {"state": "waiting"})))  # before it saw green
        assert car.step(0) == "green"
