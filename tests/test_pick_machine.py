"""The pick-and-place machine replayed on the recorded table fixture with the fake arm: the exact
sequence of states and arm commands for a good scene and for each fault."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest

import hal
from armsm.core import EventLog
from armsm.pick import PickAndPlace, PickMachineConfig
from armsm.plan import PickConfig
from hal.clock import ManualClock
from tests.helpers import recorded_table_calibration

TABLE = Path(__file__).resolve().parents[1] / "fixtures" / "recorded" / "table"
FPS = 30.0


@pytest.fixture(scope="module")
def table():
    return recorded_table_calibration()


class Rig:
    """A machine on the fake arm fed by the looping table recording, on one manual clock."""

    def __init__(self, table, uri="fake://", config=None, sink=None):
        self.clock = ManualClock()
        self.arm = hal.open_arm(uri, clock=self.clock)
        self.camera = hal.open_camera(f"recorded://{TABLE}?loop=1")
        self.m = PickAndPlace(self.arm, table, config, clock=self.clock, log=EventLog(sink))
        self.camera_on = True

    def run(self, until=lambda m: False, max_s=120.0):
        end = self.clock.now() + max_s
        while self.clock.now() < end:
            self.clock.advance(1 / FPS)
            self.m.step(self.camera.read() if self.camera_on else None)
            if until(self.m):
                return
        raise AssertionError(f"still in {self.m.state} after {max_s} s")

    def commands(self):
        return [(c.name, *c.args) for c in self.arm.commands
                if c.name not in ("pose", "alarms", "info")]


def brick_sequence(bx, by, r, tx, ty):
    up, down, place = -5.0, -53.0, -51.0
    return [("move_to", bx, by, up, r, "jump"), ("move_to", bx, by, down, r, "movl"),
            ("gripper", "close"), ("move_to", bx, by, up, r, "movl"),
            ("move_to", tx, ty, up, r, "jump"), ("move_to", tx, ty, place, r, "movl"),
            ("gripper", "open"), ("move_to", tx, ty, up, r, "movl")]


@pytest.mark.slow
def test_good_scene_exact_states_and_commands(table):
    rig = Rig(table)
    rig.m.semaphore("green")
    rig.run(lambda m: m.state == "waiting")
    # bricks nearest the arm first: black (-> tag 2), red (-> 3), white (-> 1)
    # positions from the scene's truth (bricks at (170, -10), (200, 60), (220, -40); tags 2, 3
    # and 1 at (290, 0), (270, -100), (270, 100)); located within 0.8 mm, r within 1 deg
    expected = (brick_sequence(170, -10, -10, 290, 0) + brick_sequence(200, 60, -70, 270, -100)
                + brick_sequence(220, -40, 55, 270, 100) + [("home",)])
    # from home (200, 0, 50) a jump would lift to z = 70 over (170, -10): J2 below its range;
    # the first move, with nothing held, is a joint move instead
    expected[0] = expected[0][:5] + ("movj",)
    got = rig.commands()
    assert [c[0] for c in got] == [c[0] for c in expected]
    for g, e in zip(got, expected):
        if g[0] == "move_to":
            assert g[5] == e[5]  # the mode
            assert g[3] == pytest.approx(e[3], abs=1e-6)  # heights come from the config
            assert abs(g[1] - e[1]) < 0.8 and abs(g[2] - e[2]) < 0.8 and abs(g[4] - e[4]) < 1.0
        else:
            assert g == e
    states = rig.m.log.states()
    assert states[:4] == ["waiting", "perceiving", "planning", "executing_move"]
    assert states[-3:] == ["done", "homing", "waiting"]
    assert states.count("executing_grip") == 3 and states.count("executing_release") == 3
    assert rig.m.summary()["placed"] == 3
    assert rig.m.cycles == 1  # homed after carrying out the plan


def test_nothing_happens_until_green(table):
    rig = Rig(table)
    for _ in range(60):
        rig.clock.advance(1 / FPS)
        rig.m.step(rig.camera.read())
    assert rig.m.state == "waiting" and rig.commands() == []


def test_alarm_mid_move_faults_then_recovers(table):
    rig = Rig(table)
    rig.m.semaphore("green")
    rig.run(lambda m: m.state == "executing_move")
    rig.arm.schedule_alarm(0x44, after_s=0.2)
    rig.run(lambda m: m.state == "waiting")
    states = rig.m.log.states()
    assert states[-4:] == ["executing_move", "fault", "homing", "waiting"]
    assert "AlarmError" in rig.m.fault_reason and "J3 positive limit" in rig.m.fault_reason
    names = [c[0] for c in rig.commands()]
    assert names[-4:] == ["move_to", "stop", "clear_alarms", "home"]
    assert rig.arm.alarms() == []


@pytest.mark.slow
def test_red_mid_plan_finishes_the_motion_then_pauses(table):
    rig = Rig(table)
    rig.m.semaphore("green")
    rig.run(lambda m: m.state == "executing_grip")
    rig.m.semaphore("red")
    n = len(rig.commands())
    rig.run(lambda m: m.state == "paused")
    assert len(rig.commands()) == n  # the grip finished, nothing new was started
    rig.clock.advance(5.0)
    for _ in range(30):
        rig.clock.advance(1 / FPS)
        rig.m.step(rig.camera.read())
    assert rig.m.state == "paused" and len(rig.commands()) == n
    rig.m.semaphore("green")
    assert rig.m.state == "executing_move"  # resumed with the next step: the lift
    name, x, y, z = rig.commands()[-1][:4]
    assert name == "move_to" and abs(x - 170) < 0.8 and abs(y + 10) < 0.8 and z == -5.0
    rig.run(lambda m: m.state == "waiting")
    assert rig.m.summary()["placed"] == 3


def test_red_before_executing_goes_back_to_waiting(table):
    rig = Rig(table)
    rig.m.semaphore("green")
    rig.run(lambda m: m.steps >= 2)
    rig.m.semaphore("red")
    assert rig.m.state == "waiting" and rig.commands() == []


def test_camera_that_stops_while_perceiving(table):
    rig = Rig(table)
    rig.m.semaphore("green")
    rig.camera_on = False
    rig.run(lambda m: m.state == "waiting")
    assert rig.m.log.states() == ["waiting", "perceiving", "fault", "homing", "waiting"]
    assert rig.m.fault_reason.startswith("camera stopped: no frame for ")
    assert rig.m.fault_reason.endswith(" s while perceiving")
    t = {e.dst: e.t for e in rig.m.log.events if e.kind == "transition"}
    assert t["fault"] - t["perceiving"] == pytest.approx(2.0, abs=1.5 / FPS)  # camera_timeout_s
    assert [c[0] for c in rig.commands()] == ["stop", "home"]
    assert rig.m.cycles == 1  # homed after recovering from the fault


def test_out_of_reach_bricks_are_skipped_with_reasons(table):
    rig = Rig(table, uri="fake://?limits=ros2")  # J3 <= 70: the near bricks are out of reach
    rig.m.semaphore("green")
    rig.run(lambda m: m.state == "waiting")
    skipped = rig.m.summary()["skipped"]
    assert sorted(s["color"] for s in skipped) == ["black", "red"]
    assert all(s["reason"].startswith("unreachable: ") and "J3" in s["reason"] for s in skipped)
    assert rig.m.summary()["placed"] == 1
    assert [e.trigger for e in rig.m.log.events if e.kind == "decision"].count("skip") == 2


@pytest.mark.slow
def test_missing_drop_tag_is_skipped(table):
    cfg = PickMachineConfig(pick=PickConfig(drop_tags={"red": 9, "black": 2, "white": 1}))
    rig = Rig(table, config=cfg)
    rig.m.semaphore("green")
    rig.run(lambda m: m.state == "waiting")
    (skip,) = rig.m.summary()["skipped"]
    assert skip["color"] == "red" and skip["reason"] == "drop tag 9 for red is not visible"
    assert rig.m.summary()["placed"] == 2


def test_arm_that_stops_answering_ends_stopped(table):
    rig = Rig(table)
    rig.m.semaphore("green")
    rig.run(lambda m: m.state == "executing_move")
    rig.arm.disconnect()
    rig.run(lambda m: m.state == "stopped", max_s=5)
    assert "NotRespondingError" in rig.m.log.events[-1].reason


@pytest.mark.slow
def test_motion_timeout_is_a_fault(table):
    cfg = PickMachineConfig(motion_margin_s=0.5)
    rig = Rig(table, config=cfg)
    rig.m.semaphore("green")
    rig.run(lambda m: m.state == "executing_move")
    started, expected_s = rig.m.motion.started, rig.m.motion.expected_s
    rig.arm.stall()  # the move makes no progress
    rig.run(lambda m: m.log.reasons("fault"))
    (reason,) = rig.m.log.reasons("fault")
    assert reason.startswith("timeout: above brick (joint move) (move) did not finish")
    fault_t = next(e.t for e in rig.m.log.events if e.trigger == "fault")
    assert abs(fault_t - (started + expected_s + 0.5)) <= 2 / FPS  # expected time + margin
    # still stalled: homing cannot finish either, so the machine ends stopped, not looping
    rig.run(lambda m: m.state == "stopped", max_s=120)
    assert rig.m.log.reasons("stop")[-1].startswith("recovery failed: timeout: homing")


def test_stop_from_any_state(table):
    rig = Rig(table)
    rig.m.stop()
    assert rig.m.state == "stopped"
    rig.m.semaphore("green")
    assert rig.m.state == "stopped"  # stays stopped
    rig = Rig(table)
    rig.m.semaphore("green")
    rig.run(lambda m: m.state == "executing_grip")
    rig.m.stop("operator")
    assert rig.m.state == "stopped" and rig.commands()[-1] == ("stop",)


def test_event_log_is_json_lines(table):
    sink = io.StringIO()
    rig = Rig(table, sink=sink)
    rig.m.semaphore("green")
    rig.run(lambda m: m.state == "executing_grip")
    lines = [json.loads(x) for x in sink.getvalue().splitlines()]
    assert lines[0] == {**lines[0], "kind": "transition", "from": "waiting", "to": "perceiving",
                        "trigger": "green"}
    plan = next(x for x in lines if x["kind"] == "decision" and x["trigger"] == "plan")
    assert len(plan["data"]["plan"]["steps"]) == 24
    assert all({"time", "from", "to", "trigger", "reason", "data"} <= set(x) for x in lines)


def test_listeners_and_bad_semaphore(table):
    rig = Rig(table)
    seen, decisions = [], []
    rig.m.on_transition(lambda e: seen.append((e.src, e.dst)))
    rig.m.on_decision(lambda e: decisions.append(e.trigger))
    rig.m.go()
    rig.run(lambda m: m.state == "executing_move")
    assert seen[:2] == [("waiting", "perceiving"), ("perceiving", "planning")]
    assert decisions[0] == "plan"
    with pytest.raises(ValueError, match="green"):
        rig.m.semaphore("amber")


def test_cli_pick_on_the_dobot_device_simulator_over_udp(serve_sim, tmp_path):
    """The whole pick on the real driver, its exactly-once link and the device simulator (real
    time, 25x): every move the plan makes is one the driver accepts — it checks jumps the way
    the Magician runs them, from where the arm is, so the plan must too."""
    import json

    from click.testing import CliRunner

    from calib.table import save_table
    from cli.main import cli
    from hal.dobot.simulator import DobotDevice

    _, uri = serve_sim("udp", DobotDevice(time_scale=25.0))
    table = tmp_path / "table.yaml"
    save_table(table, recorded_table_calibration())
    res = CliRunner().invoke(cli, ["pick", "--hal", uri, "--camera", f"recorded://{TABLE}?loop=1",
                                   "--table", str(table), "--go", "--max-time", "60"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    assert summary["placed"] == 3 and summary["fault"] == "" and not summary["skipped"], summary


@pytest.mark.parametrize("method", ["seed", "projective"])
def test_a_table_calibration_that_cannot_locate_brick_tops_is_refused_up_front(method):
    """Without the camera's pose (the seed method, or a homography made without intrinsics)
    brick tops above the table cannot be located: the machine refuses to start, naming the
    fix, rather than failing on its first look after green."""
    from calib.table import CalibrationError, calibrate_table, load_layout
    from vision.detect import DetectorConfig, TagDetector

    f = hal.open_camera(f"recorded://{TABLE}").read()
    dets = TagDetector(DetectorConfig(quad_decimate=1.0)).detect(f.image)
    flat = calibrate_table(dets, load_layout("seed"), f.size, method=method)
    assert not flat.maps_heights and recorded_table_calibration().maps_heights
    with pytest.raises(CalibrationError, match="calibrate the table with the camera intrinsics"):
        PickAndPlace(hal.open_arm("fake://"), flat)
    flat_config = PickMachineConfig(pick=PickConfig(brick_height_mm=0.0))  # flat "bricks"
    PickAndPlace(hal.open_arm("fake://"), flat, flat_config)
