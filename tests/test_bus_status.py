"""What a cell tells its members (in-process bus): late joiners recall the present (state and
semaphore), the arm says why it is not moving, observations are latest-wins with their age, and
the pick machine refuses to plan from stale ones."""

from __future__ import annotations

import time

import pytest

import hal
from armsm.bus import encode, open_bus
from armsm.bus.link import DetectionFeed, MachineLink, publish_detections
from armsm.perceive import Observation
from armsm.pick import PickAndPlace, PickMachineConfig
from armsm.run import run
from hal.clock import ManualClock
from tests.helpers import TABLE_RECORDING, inproc_cell, raw, recorded_table_calibration


@pytest.fixture(scope="module")
def observations():
    """Three located observations of the recorded table fixture's frames."""
    p = PickMachineConfig().perception(recorded_table_calibration())
    cam = hal.open_camera(f"recorded://{TABLE_RECORDING}")
    return [(p.observe(f), p.last_result) for f in cam]


def fake_arm_machine(**config):
    clock = ManualClock()
    arm = hal.open_arm("fake://", clock=clock)
    return PickAndPlace(arm, None, PickMachineConfig(**config), clock=clock)


def test_a_late_joiner_recalls_the_state_and_semaphore():
    uri = inproc_cell("recall")
    m = fake_arm_machine()
    link = MachineLink(m, open_bus(uri, role="arm"))
    with open_bus(uri, role="operator") as op:
        op.announce()
        link.pump()
        op.publish("semaphore", {"color": "red", "reason": "lunch"})
        link.pump()
        with open_bus(uri, role="viewer") as late:  # joins after all that
            got = {(x.topic, x.sender): x.body for x in late.recall()}
    state = got[("state", link.bus.sender)]
    assert state["state"] == "waiting" and state["semaphore"] == "red"
    assert state["why"] == f"waiting for the semaphore: red from {op.sender}"
    assert got[("semaphore", op.sender)] == {"color": "red", "reason": "lunch"}
    link.bus.close()


def test_the_arm_says_why_it_waits():
    uri = inproc_cell("why")
    m = fake_arm_machine()
    link = MachineLink(m, open_bus(uri, role="arm"), require=["carrier"])
    assert link.why == "waiting for the semaphore (none received yet)"
    with open_bus(uri, role="operator") as op:
        op.announce()
        op.publish("semaphore", {"color": "green"})
        link.pump()
        assert m.state == "waiting"
        assert link.why == f"green from {op.sender}, waiting for carrier (not present)"
        with open_bus(uri, role="carrier") as car:
            car.announce()
            link.pump()
            assert m.state == "perceiving" and link.why == ""
    whys = [e.reason for e in m.log.events if e.kind == "decision" and e.trigger == "why"]
    assert whys == ["waiting for the semaphore (none received yet)",
                    f"green from {op.sender}, waiting for carrier (not present)"]
    link.bus.close()


def test_observations_latest_wins_per_camera_with_their_age(observations):
    uri = inproc_cell("latest")
    with open_bus(uri, role="arm") as arm, open_bus(uri, role="camera") as c1, \
            open_bus(uri, role="camera") as c2:
        c1.announce()
        c2.announce()
        feed = DetectionFeed(arm)
        arm.watch_presence()
        for obs, res in observations:  # a burst from camera 1: only its newest counts
            publish_detections(c1, res, obs, latency_s=0.25)
        obs, res = observations[0]
        publish_detections(c2, res, obs)
        feed.update()
        got = feed.take()
        assert feed.received == 4 and feed.replaced == 2 and len(got) == 2
        assert got[0].t == observations[-1][0].t  # camera 1's newest, sent first
        assert 0.25 <= got[0].age_s < 5 and 0 <= got[1].age_s < got[0].age_s
        assert feed.take() == []  # each handed over once
        # an observation sent 3 s ago (the envelope's time) is 3 s old
        body = {"tags": [], "located": obs.as_dict()}
        raw(arm, "detections", encode(99, c2.sender, body, t=time.time() - 3.0))
        feed.update()
        (late,) = feed.take()
        assert 3.0 <= late.age_s < 8


def test_stale_observations_are_not_planned_from(observations):
    m = fake_arm_machine(max_observation_age_s=0.5)
    m.semaphore("green")
    obs = observations[0][0]
    old = [Observation(obs.t, obs.tags, obs.bricks, obs.table_z_mm, obs.size, age_s=1.5)]

    class Feed:  # stale observations, one a step (the run loop's feed interface)
        pending = 1

        def update(self, timeout=0.0):
            return None

        def take(self):
            return list(old)

    r = run(m, feed=Feed(), until=lambda mm: mm.state != "perceiving", max_time=10)
    stale = [e for e in m.log.events if e.trigger == "stale"]
    assert len(stale) == 1 and "1.50 s old (limit 0.5 s)" in stale[0].reason
    assert m.plan is None  # never planned
    assert r.faults and "stale" in r.faults[0] and "camera stopped" in r.faults[0]

    fresh = fake_arm_machine(max_observation_age_s=0.5)
    fresh.semaphore("green")
    young = [Observation(obs.t, obs.tags, obs.bricks, obs.table_z_mm, obs.size, age_s=0.1)]

    class YoungFeed(Feed):
        def take(self):
            return list(young)

    run(fresh, feed=YoungFeed(), until=lambda mm: mm.state != "perceiving", max_time=10)
    assert fresh.plan is not None and not any(e.trigger == "stale" for e in fresh.log.events)


def test_waiting_for_cameras_waits_saying_why_and_plans_once_fresh_ones_come(observations):
    """With ``waiting_for_cameras()`` (``armsm pick --perception bus``) a silent, then stale,
    camera is waited for far beyond the camera timeout, the machine says why in words that
    stay the same while the reason lasts, and it plans as soon as fresh observations come."""
    config = PickMachineConfig(max_observation_age_s=0.5).waiting_for_cameras()
    assert config.camera_timeout_s == float("inf") and "perceiving" not in config.timeouts
    clock = ManualClock()
    m = PickAndPlace(hal.open_arm("fake://", clock=clock), None, config, clock=clock)
    m.semaphore("green")
    obs = observations[0][0]
    feed = []

    class Feed:  # what the test puts in, one a step (the run loop's feed interface)
        pending = 0

        def update(self, timeout=0.0):
            return None

        def take(self):
            return [feed.pop(0)] if feed else []

    whys = []

    def note(mm, *_):
        whys.append(mm.perceiving_why)

    run(m, feed=Feed(), until=lambda mm: mm.now >= 40, max_time=60, on_step=note)
    assert m.state == "perceiving" and m.plan is None  # 40 s of silence: no fault
    assert set(whys) == {"", "perceiving: no observation for over 0.5 s"}
    old = Observation(obs.t, obs.tags, obs.bricks, obs.table_z_mm, obs.size, age_s=2.0)
    feed += [old] * 30
    whys.clear()
    run(m, feed=Feed(), until=lambda mm: not feed, max_time=60, on_step=note)
    assert m.state == "perceiving" and m.plan is None
    assert whys[-1] == "perceiving: observations stale (older than 0.5 s)"
    young = Observation(obs.t, obs.tags, obs.bricks, obs.table_z_mm, obs.size, age_s=0.1)
    feed += [young] * 10
    run(m, feed=Feed(), until=lambda mm: mm.state != "perceiving", max_time=10)
    assert m.plan is not None and not any(e.dst == "fault" for e in m.log.events)


def test_bus_semaphore_says_when_no_arm_listens():
    from tests.helpers import invoke

    r = invoke("bus", "semaphore", "green", "--bus", inproc_cell("nobody"), "--wait", "0.2")
    assert r.exit_code == 6 and "no arm is listening" in r.stderr
    r = invoke("bus", "semaphore", "green", "--bus", inproc_cell("nobody"), "--no-wait")
    assert r.exit_code == 0


@pytest.mark.parametrize(("uri", "says"), [
    ("zenoh://c?foo=1", "unknown zenoh bus option(s) foo"),
    ("zenoh://c?hub=nonsense", "bad zenoh endpoint 'nonsense'"),
    ("zenoh://c?hub=tcp/127.0.0.1:2&listen=tcp/127.0.0.1:1", "give hub= or listen=/connect="),
    ("zenoh://c?mode=router", "mode must be peer or client"),
    ("zenoh://bad.cell", "bad cell name"),
])
def test_a_bad_bus_uri_is_one_line_and_exit_1_before_joining(uri, says):
    pytest.importorskip("zenoh")
    from tests.helpers import invoke

    for args in (("bus", "echo", "--bus", uri, "--timeout", "0.1"),
                 ("pick", "--bus", uri, "--max-time", "1")):
        r = invoke(*args)
        assert r.exit_code == 1 and says in r.stderr, (args, r.output)
        assert r.stderr.count("\n") == 1 and "Traceback" not in r.output
