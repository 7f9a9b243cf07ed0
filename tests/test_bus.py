"""The bus with the in-process backend: payload validation, de-duplication, presence, and the
pick-and-place machine driven from it (semaphore, events, carrier, liveliness)."""

from __future__ import annotations

import json
import logging
import sys
import threading

import pytest
from click.testing import CliRunner

from armsm.bus import BusError, Message, Presence, decode, encode, open_bus, parse_uri
from armsm.bus.link import DetectionFeed, publish_detections
from armsm.carrier import Carrier, cargo_from_scene
from armsm.sim import BUNDLED_SCENE
from hal.simworld import world_from_file
from tests.helpers import drive, inproc_cell, raw, sim_arm

cell = inproc_cell


# -- envelope ------------------------------------------------------------------------------------
def test_encode_decode_round_trip():
    msg = decode("state", encode(7, "arm-1", {"state": "waiting"}, t=12.5))
    assert msg == Message("state", 7, 12.5, "arm-1", {"state": "waiting"})
    doc = json.loads(encode(1, "x", {}))
    assert set(doc) == {"v", "seq", "t", "sender", "body"} and doc["v"] == 1


@pytest.mark.parametrize("payload", [
    b"\xff\xfe not json", "[]", "42", "{", json.dumps({"v": 2, "seq": 1, "t": 0, "sender": "a",
                                                        "body": {}}),
    json.dumps({"seq": 1, "t": 0, "sender": "a", "body": {}}),
    json.dumps({"v": 1, "seq": True, "t": 0, "sender": "a", "body": {}}),
    json.dumps({"v": 1, "seq": -1, "t": 0, "sender": "a", "body": {}}),
    json.dumps({"v": 1, "seq": 1, "t": "now", "sender": "a", "body": {}}),
    json.dumps({"v": 1, "seq": 1, "t": 0, "sender": "", "body": {}}),
    json.dumps({"v": 1, "seq": 1, "t": 0, "sender": "a", "body": [1]}),
])
def test_malformed_and_unknown_version_payloads_are_logged_and_dropped(payload, caplog):
    with open_bus(cell()) as b:
        b.subscribe("*")
        raw(b, "semaphore", payload)
        with caplog.at_level(logging.WARNING, "armsm.bus"):
            assert b.poll() == []
        assert b.dropped == 1
        assert "dropped" in caplog.text


def test_duplicates_and_late_messages_are_dropped_per_sender():
    with open_bus(cell()) as b:
        b.subscribe("semaphore")
        for seq, sender in [(3, "a"), (3, "a"), (2, "a"), (1, "b"), (4, "a"), (1, "b")]:
            raw(b, "semaphore", encode(seq, sender, {"color": "green"}))
        got = [(m.sender, m.seq) for m in b.poll()]
        assert got == [("a", 3), ("b", 1), ("a", 4)]
        assert b.dropped == 3


def test_publish_subscribe_presence_and_no_echo_to_self():
    uri = cell()
    with open_bus(uri, role="arm") as a, open_bus(uri, role="carrier") as c:
        a.subscribe("semaphore")
        a.watch_presence()
        c.subscribe("state")
        c.announce()
        assert a.poll() == [Presence("carrier", c.sender, True)]
        c.publish("semaphore", {"color": "green"})
        c.publish("events", {"ignored": "not subscribed"})
        a.publish("semaphore", {"color": "red"})  # not back to a itself
        msgs = a.poll()
        assert [(m.topic, m.body["color"], m.seq) for m in msgs] == [("semaphore", "green", 1)]
        assert c.poll() == []
        c.close()
        assert a.poll() == [Presence("carrier", c.sender, False)]


def test_uris_and_errors(monkeypatch):
    assert parse_uri("zenoh://cell?listen=tcp/127.0.0.1:1,tcp/127.0.0.1:2") == (
        "zenoh", "cell", {"listen": ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]})
    for bad in ("http://x", "inproc://", "inproc://a b", "inproc://c?x=1"):
        with pytest.raises(BusError):
            open_bus(bad)
    with open_bus(cell()) as b, pytest.raises(BusError, match="unknown topic"):
        b.publish("nope", {})
    monkeypatch.setitem(sys.modules, "zenoh", None)  # import zenoh fails
    with pytest.raises(BusError, match="eclipse-zenoh"):
        open_bus("zenoh://cell")


def test_zenoh_options_are_checked():
    pytest.importorskip("zenoh", reason="eclipse-zenoh not installed")
    from armsm.bus.zenoh_bus import zenoh_config

    with pytest.raises(BusError, match="unknown"):
        zenoh_config({"lisen": ["tcp/127.0.0.1:1"]})
    with pytest.raises(BusError, match="mode"):
        zenoh_config({"mode": ["router"]})


# -- the machine on the bus ----------------------------------------------------------------------
@pytest.mark.slow
def test_carrier_delivers_turns_green_and_leaves_after_the_arm_is_done():
    uri = cell()
    world, m, link = sim_arm(uri)
    watch = open_bus(uri, role="operator")
    watch.subscribe("*")
    cbus = open_bus(uri, role="carrier")
    car = Carrier(cbus, cargo_from_scene(BUNDLED_SCENE), repeat_s=0.0)
    drive(world, m, link, lambda: car.phase in ("leaving", "failed"), [lambda: car.step(0)])
    assert car.phase == "leaving", car.reason
    assert m.summary()["placed"] == 3 and m.state == "waiting"
    seen = watch.poll()
    kinds = {(x.topic, x.body.get("kind")) for x in seen if isinstance(x, Message)}
    assert {("events", "transition"), ("events", "decision"), ("events", "delivery"),
            ("commands", None), ("semaphore", None), ("state", None)} <= kinds
    # the carrier repeats green every step (repeat_s=0): the arm started only once
    assert m.log.reasons("green") == ["semaphore green"]
    car.step(0)
    link.pump()
    assert link.applied == "red"
    for b in (watch, cbus, link.bus):
        b.close()


@pytest.mark.slow
def test_replayed_green_does_not_start_twice():
    uri = cell()
    world, m, link = sim_arm(uri, empty=False)
    link.bus._queue.put(("presence", "operator", "op-1", True))  # an operator is present
    green = encode(1, "op-1", {"color": "green"})
    raw(link.bus, "semaphore", green)
    drive(world, m, link, lambda: m.state == "waiting" and m.steps > 5)
    raw(link.bus, "semaphore", green)  # duplicated / late: dropped
    drive(world, m, link, max_time=20 / 30)
    assert m.state == "waiting" and m.log.reasons("green") == ["semaphore green"]
    raw(link.bus, "semaphore", encode(2, "op-1", {"color": "purple"}))
    link.pump()  # logged and ignored
    assert link.wanted == "green"
    link.bus.close()


@pytest.mark.slow
def test_carrier_gone_pauses_after_the_current_motion_and_back_resumes():
    uri = cell()
    world, m, link = sim_arm(uri)
    cbus = open_bus(uri, role="carrier")
    car = Carrier(cbus, cargo_from_scene(BUNDLED_SCENE))
    drive(world, m, link, lambda: m.is_in("executing") and m.index >= 3, [lambda: car.step(0)])
    moving = m.state
    cbus.close()  # the carrier disappears mid-plan
    drive(world, m, link, lambda: m.state == "paused")
    ev = [e for e in m.log.events if e.trigger in ("presence-lost", "pause")]
    assert ev[0].kind == "decision" and "carrier" in ev[0].reason and "gone" in ev[0].reason
    assert ev[1].src.startswith("executing") and moving.startswith("executing")
    assert link.pause_reason.startswith("carrier")
    placed_before = len(m.placed)
    drive(world, m, link, max_time=1.0)  # stays paused
    assert m.state == "paused"
    cbus2 = open_bus(uri, role="carrier")  # a carrier comes back: sees the arm paused
    car2 = Carrier(cbus2, cargo_from_scene(BUNDLED_SCENE))
    drive(world, m, link, lambda: car2.phase in ("leaving", "failed"), [lambda: car2.step(0)])
    assert car2.phase == "leaving" and m.summary()["placed"] == 3 >= placed_before
    assert len(world.scene.bricks) == 3  # not delivered twice
    assert any(e.trigger == "presence-back" for e in m.log.events)
    cbus2.close()
    link.bus.close()


def test_stop_command_stops_the_machine():
    uri = cell()
    world, m, link = sim_arm(uri)
    with open_bus(uri, role="operator") as op:
        op.announce()
        op.publish("commands", {"cmd": "stop", "reason": "e-stop"})
        op.publish("commands", {"cmd": "dance"})  # unknown: ignored
        link.pump()
    assert m.state == "stopped" and "e-stop" in m.log.reasons("stop")[0]
    link.bus.close()


def test_detections_from_a_camera_process_reach_an_arm():
    from vision.pipeline import VisionConfig, VisionStep

    uri = cell()
    world = world_from_file(BUNDLED_SCENE)
    vision = VisionStep(VisionConfig(roi_tracking=False))
    with open_bus(uri, role="camera") as cam, open_bus(uri, role="arm") as arm:
        feed = DetectionFeed(arm)
        for _ in range(3):
            f = world.camera.read()
            publish_detections(cam, vision.step(f.image, f.timestamp))
        raw(arm, "detections", encode(99, "cam-x", {"no": "tags"}))
        body = feed.update()
        assert feed.received == 3 and feed.sender == cam.sender
        assert sorted(t["id"] for t in body["tags"]) == [0, 1, 2, 3, 4]
        assert len(body["tags"][0]["corners"]) == 4


@pytest.mark.slow
def test_cli_pick_on_the_bus_with_a_carrier_thread():
    from cli.main import cli

    uri = cell()
    cbus = open_bus(uri, role="carrier")
    car = Carrier(cbus, cargo_from_scene(BUNDLED_SCENE), wait_arm_s=30)
    t = threading.Thread(target=car.run, args=(60,), daemon=True)
    t.start()
    res = CliRunner().invoke(cli, ["pick", "--bus", uri, "--empty-table", "--speed", "200"])
    t.join(10)
    cbus.close()
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    assert summary["placed"] == 3 and summary["bricks_on_their_tags"] == 3
    assert car.phase == "gone"


def test_cli_bus_echo_inproc_times_out_quietly():
    from cli.main import cli

    res = CliRunner().invoke(cli, ["bus", "echo", "--bus", cell(), "--timeout", "0.2"])
    assert res.exit_code == 0 and res.stdout == ""
