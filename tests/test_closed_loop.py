"""The closed-loop simulator: a simulated arm whose gripper carries bricks, the renderer as its
camera, and the pick-and-place machine running the whole seed scenario."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from click.testing import CliRunner

import hal
from armsm.pick import PickAndPlace
from armsm.run import run
from armsm.sim import BUNDLED_SCENE, calibrate_world
from hal.simworld import forget_worlds, world_from_file
from vision.render import Brick


def run_world(world, machine, max_time=100.0):
    """Green, then one pick cycle on the world's camera (the library's run loop)."""
    machine.semaphore("green")
    result = run(machine, world.camera, until="cycle", max_time=max_time)
    assert result.reason == "cycle" and result.ok, result
    return result


def on_tag_errors(world, drop=None):
    drop = drop or {"red": 3, "black": 2, "white": 1}
    tags = {t.id: t for t in world.scene.tags}
    return {b.color: math.hypot(b.x_mm - tags[drop[b.color]].x_mm,
                                b.y_mm - tags[drop[b.color]].y_mm) for b in world.scene.bricks}


@pytest.mark.slow
def test_bricks_end_on_their_tags():
    world = world_from_file(BUNDLED_SCENE)
    table = calibrate_world(world)
    m = PickAndPlace(world.arm, table, clock=world.clock)
    run_world(world, m)
    assert m.summary()["placed"] == 3
    errors = on_tag_errors(world)
    assert max(errors.values()) < 3.0, errors
    assert world.arm.held is None


@pytest.mark.slow
def test_two_touching_bricks_of_one_colour_are_skipped_not_gripped_between():
    """Two black bricks side by side look like one 30 x 30 mm blob: the machine skips it with
    the reason and carries the other bricks; the black pair stays where it was."""
    world = world_from_file(BUNDLED_SCENE)
    world.scene.bricks[:] = [Brick("red", 200, 60, 20), Brick("white", 220, -40, -35),
                             Brick("black", 170, -10, 0), Brick("black", 170, 5, 0)]
    table = calibrate_world(world)
    m = PickAndPlace(world.arm, table, clock=world.clock)
    run_world(world, m)
    s = m.summary()
    assert s["placed"] == 2 and len(s["skipped"]) == 1, s
    assert s["skipped"][0]["color"] == "black"
    assert "is not one 30 x 15 mm brick" in s["skipped"][0]["reason"]
    errors = on_tag_errors(world)
    assert errors["red"] < 3.0 and errors["white"] < 3.0
    blacks = [(b.x_mm, b.y_mm) for b in world.scene.bricks if b.color == "black"]
    assert blacks == [(170, -10), (170, 5)]


def test_gripper_takes_only_a_brick_under_it():
    world = world_from_file(BUNDLED_SCENE)
    arm = world.arm
    b = world.scene.bricks[0]
    top = world.scene.table_z_mm + b.height_mm
    arm.wait(arm.move_to(b.x_mm + 20, b.y_mm, top - 5))  # 20 mm off: nothing to take
    arm.wait(arm.gripper("close"))
    assert arm.held is None
    arm.wait(arm.gripper("open"))
    arm.wait(arm.move_to(b.x_mm, b.y_mm, top - 5, 30))
    arm.wait(arm.gripper("close"))
    assert arm.held == 0
    arm.wait(arm.move_to(250, 0, top + 30, 30))
    arm.wait(arm.move_to(250, 0, top - 5, 60))  # turned by 30 deg on the way
    arm.wait(arm.gripper("open"))
    moved = world.scene.bricks[0]
    assert math.hypot(moved.x_mm - 250, moved.y_mm - 0) < 1e-6
    assert moved.yaw_deg == pytest.approx(b.yaw_deg + 30)


def test_carried_brick_is_rendered_under_the_gripper():
    world = world_from_file(BUNDLED_SCENE)
    arm, b = world.arm, world.scene.bricks[1]
    arm.wait(arm.move_to(b.x_mm, b.y_mm, world.scene.table_z_mm + b.height_mm - 5))
    arm.wait(arm.gripper("close"))
    arm.wait(arm.move_to(250, 80, 0))
    truth = world.camera.read().truth
    assert truth["bricks"][1]["world"][:2] == pytest.approx([250, 80], abs=1e-6)


def test_sim_uris_share_one_world():
    forget_worlds()
    try:
        arm = hal.open_arm(f"sim://{BUNDLED_SCENE}")
        cam = hal.open_camera(f"sim://{BUNDLED_SCENE}")
        t0 = arm.clock.now()
        cam.read()
        assert arm.clock.now() == pytest.approx(t0 + 1 / 30)  # the camera drives the clock
    finally:
        forget_worlds()


@pytest.mark.slow
def test_unreachable_brick_is_skipped_in_the_loop():
    world = world_from_file(BUNDLED_SCENE)
    world.scene.bricks.append(Brick("red", 330, 150, 0))  # far out, beyond reach at the table
    table = calibrate_world(world)
    m = PickAndPlace(world.arm, table, clock=world.clock)
    run_world(world, m)
    s = m.summary()
    assert s["placed"] == 3 and len(s["skipped"]) == 1
    assert s["skipped"][0]["reason"].startswith("unreachable")


@pytest.mark.slow
def test_cli_pick_on_the_simulator(tmp_path):
    from cli.main import cli

    log = tmp_path / "events.jsonl"
    r = CliRunner().invoke(cli, ["pick", "--go", "--log", str(log), "--save-frames",
                                 str(tmp_path / "frames")])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["placed"] == 3 and summary["bricks_on_their_tags"] == 3
    events = [json.loads(x) for x in log.read_text().splitlines()]
    assert events[0]["trigger"] == "green" and events[-1]["to"] == "waiting"
    assert len(list((tmp_path / "frames").glob("*.png"))) >= 5
    assert "perceiving -> planning" in r.stderr


def test_cli_pick_waits_without_go_and_refuses_half_a_rig():
    from cli.main import cli

    r = CliRunner().invoke(cli, ["pick", "--max-time", "1"])
    assert r.exit_code == 6 and json.loads(r.stdout)["state"] == "waiting"
    assert "use --go" in r.stderr and "gave up" in r.stderr
    r = CliRunner().invoke(cli, ["pick", "--hal", "fake://"])
    assert r.exit_code == 2 and "both --hal and --camera" in r.output


def test_cli_graph():
    from cli.main import cli

    r = CliRunner().invoke(cli, ["graph", "pick"])
    assert r.exit_code == 0 and r.output.startswith("stateDiagram-v2")
    assert "waiting --> perceiving: green" in r.output
    r = CliRunner().invoke(cli, ["graph", "pick", "--format", "dot", "--state", "executing_grip"])
    assert r.exit_code == 0 and r.output.startswith("digraph PickAndPlace")
    assert ('"executing_grip" [label="grip", id="state:executing_grip", '
            'style="rounded,filled"') in r.output
    r = CliRunner().invoke(cli, ["graph", "pick", "--state", "nowhere"])
    assert r.exit_code == 2


def test_scene_file_is_packaged():
    assert Path(BUNDLED_SCENE).is_file()
