"""The library's run loop (``armsm.run``): end conditions, results, pacing, Ctrl-C, and the
README's embedding example run verbatim; the CLI's exit codes that come from it."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from armsm.core import EventLog
from armsm.pick import PickAndPlace
from armsm.run import RunResult, run
from armsm.sim import BUNDLED_SCENE, BUNDLED_TABLE, calibrate_world
from armsm.track import TrackAndGrasp, sim_config
from calib.table import load_table
from hal.simtrack import Block, TrackWorld
from hal.simworld import world_from_file
from tests.helpers import invoke

ROOT = Path(__file__).resolve().parents[1]


def sim_pick(**kw):
    world = world_from_file(BUNDLED_SCENE)
    m = PickAndPlace(world.arm, load_table(BUNDLED_TABLE), clock=world.clock, **kw)
    return world, m


@pytest.mark.slow
def test_one_cycle_places_the_bricks_and_says_why_it_ended():
    world, m = sim_pick()
    m.semaphore("green")
    r = run(m, world.camera, until="cycle")
    assert isinstance(r, RunResult)
    assert (r.reason, r.ok, r.state, r.cycles, r.placed) == ("cycle", True, "waiting", 1, 3)
    assert r.faults == [] and r.skipped == [] and not r.nothing_to_do
    assert r.clock == "virtual" and 10 < r.time_s < 40 and r.wall_s < r.time_s
    assert r.steps == m.steps and r.summary["placed"] == 3
    d = r.as_dict()
    assert d["ended"] == "cycle" and d["clock"] == "virtual" and json.dumps(d)


def test_waiting_for_green_gives_up_at_max_time():
    world, m = sim_pick()
    r = run(m, world.camera, until="cycle", max_time=2.0)
    assert (r.reason, r.ok, r.state, r.placed) == ("max-time", False, "waiting", 0)
    assert 2.0 <= r.time_s < 2.0 + 2 / 30  # the world camera moves the clock 1/30 s a frame


def test_an_empty_table_is_nothing_to_do_and_counts_as_done():
    world, m = sim_pick()
    world.scene.bricks[:] = []
    m.semaphore("green")
    r = run(m, world.camera)
    assert r.ok and r.nothing_to_do and r.placed == 0 and r.reason == "cycle"


def test_a_fault_on_the_way_is_not_ok_even_when_the_cycle_ends():
    world, m = sim_pick()
    m.semaphore("green")
    run(m, world.camera, until=lambda mm: mm.is_in("executing"))
    world.arm.schedule_alarm(0x44)  # an alarm during the plan: fault, recover, home
    r = run(m, world.camera, until="cycle")
    assert r.reason == "cycle" and r.state == "waiting" and not r.ok
    assert r.faults and "0x44" in r.faults[0]


@pytest.mark.slow
def test_until_callable_and_stopped():
    world, m = sim_pick()
    m.semaphore("green")
    r = run(m, world.camera, until=lambda mm: mm.state == "planning" or mm.is_in("executing"))
    assert r.reason == "until" and r.ok and m.is_in("executing")

    def stop_after_a_grip(mm, _frame):
        if mm.state == "executing_grip":
            mm.stop("operator said stop")

    r = run(m, world.camera, until="stopped", on_step=stop_after_a_grip)
    assert (r.reason, r.state, r.ok, r.faults) == ("stopped", "stopped", True, [])
    # a stop that ends a run meant to finish a cycle: not done
    world2, m2 = sim_pick()
    m2.semaphore("green")
    r2 = run(m2, world2.camera, on_step=stop_after_a_grip)
    assert (r2.reason, r2.ok) == ("stopped", False)


def test_ctrl_c_halts_the_arm_and_is_reported():
    world, m = sim_pick()
    m.semaphore("green")

    def interrupt(mm, _frame):
        if mm.is_in("executing") and mm.index == 2:
            raise KeyboardInterrupt

    r = run(m, world.camera, on_step=interrupt)
    assert (r.reason, r.ok, r.state) == ("interrupted", False, "stopped")
    assert "interrupted" in m.log.reasons("stop")[0]
    arm = world.arm
    p0 = arm.pose()
    world.clock.advance(5.0)
    assert arm.pose() == p0  # the motion under way was halted, nothing queued runs on


def test_a_virtual_clock_nothing_moves_advances_one_frame_period():
    import hal

    arm = hal.open_arm("fake://?model=dofbot")  # virtual time; no camera moves it
    m = TrackAndGrasp(arm, sim_config(), clock=arm.clock)
    m.go()
    r = run(m, None, until=lambda mm: mm.steps >= 10, fps=20.0)
    assert r.reason == "until" and r.time_s == pytest.approx(9 / 20.0)


def test_speed_paces_a_virtual_clock_against_the_wall():
    world, m = sim_pick()
    t0 = time.monotonic()
    r = run(m, world.camera, max_time=1.0, speed=4.0)  # 1 s of virtual time at 4x: >= 0.25 s
    assert time.monotonic() - t0 >= 0.24 and r.reason == "max-time"


def test_bad_arguments_are_refused():
    world, m = sim_pick()
    for kw in ({"until": "forever"}, {"fps": 0}, {"speed": float("nan")},
               {"max_time": float("inf")}, {"rate": -1}):
        with pytest.raises(ValueError):
            run(m, world.camera, **kw)


@pytest.mark.slow
def test_track_cycle_ends_when_the_tag_is_placed_and_the_arm_is_back():
    world = TrackWorld(Block(x=25.0, y=255.0))
    m = TrackAndGrasp(world.arm, sim_config(), clock=world.clock, log=EventLog())
    m.go()
    r = run(m, world.camera, until="cycle", max_time=30)
    assert (r.reason, r.ok, r.placed, r.cycles) == ("cycle", True, 1, 1)
    assert r.state == "searching" and m.log.states()[-2:] == ["returning", "searching"]


def test_calibration_shipped_with_the_bundled_scene_is_current():
    """``armsm/scenes/table.calibration.yaml`` maps pixels as a fresh calibration does."""
    import numpy as np

    fresh = calibrate_world(world_from_file(BUNDLED_SCENE))
    shipped = load_table(BUNDLED_TABLE)
    uv = [(u, v) for u in range(40, 640, 120) for v in range(40, 480, 110)]
    for h in (0.0, 15.0):
        assert np.abs(fresh.pixel_to_table(uv, h) - shipped.pixel_to_table(uv, h)).max() < 0.01


@pytest.mark.slow
def test_readme_embedding_example_runs_verbatim_and_ends(tmp_path):
    text = (ROOT / "README.md").read_text()
    start = text.index("Embedding it in another application")
    code = re.search(r"```python\n(.*?)```", text[start:], re.S).group(1)
    assert "sim://" in code and "run(machine" in code
    (tmp_path / "armsm").mkdir()  # the example's relative paths, as in the repository root
    shutil.copytree(ROOT / "armsm" / "scenes", tmp_path / "armsm" / "scenes")
    (tmp_path / "example.py").write_text(code)
    p = subprocess.run([sys.executable, "example.py"], cwd=tmp_path, capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.splitlines()[-1].startswith("3 placed; cycle ok")
    assert "homing -> waiting" in p.stdout
    events = [json.loads(x) for x in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert events[-1]["to"] == "waiting"


# -- the CLI's exit codes ---------------------------------------------------------------------


@pytest.mark.slow
def test_cli_pick_exit_codes_tell_success_from_giving_up():
    ok = invoke("pick", "--go")
    assert ok.exit_code == 0, ok.output
    summary = json.loads(ok.stdout.strip().splitlines()[-1])
    assert summary["ended"] == "cycle" and summary["clock"] == "virtual"
    assert summary["placed"] == 3 == summary["bricks_on_their_tags"]

    waited = invoke("pick", "--max-time", "1")  # no --go: nobody turns it green
    assert waited.exit_code == 6
    assert "gave up (max-time) after 1.0 s on the virtual clock, in waiting" in waited.stderr
    assert json.loads(waited.stdout.strip().splitlines()[-1])["ok"] is False

    empty = invoke("pick", "--go", "--empty-table")
    assert empty.exit_code == 0 and "nothing to do" in empty.stderr


def test_cli_track_gives_up_at_max_time_with_exit_6():
    r = invoke("track", "--max-time", "0.5")
    assert r.exit_code == 6 and "gave up (max-time)" in r.stderr
    assert json.loads(r.stdout.strip().splitlines()[-1])["placed"] == 0
