"""Track and grasp in closed loop (``hal.simtrack``): the wrist camera is rendered from the fake
DOFBOT's servo angles every frame, so the arm's moves change what the machine sees. A moving
tag block is followed (the centring error converges) and, once it rests, grasped; the grasp
target is within 2 mm (x, y) and 2 mm (z, the block's middle) of the block's true position."""

from __future__ import annotations

import math

import numpy as np
import pytest

from armsm.run import run
from armsm.track import TrackAndGrasp, sim_config
from hal.simtrack import Block, TrackWorld

TOL_XY_MM, TOL_Z_MM = 2.0, 2.0


def _run(world, machine, until, max_s):
    """The library's run loop on the wrist camera until ``until(machine)``."""
    r = run(machine, world.camera, until=until, max_time=max_s)
    assert r.reason == "until", f"still in {machine.state} after {max_s} s"


@pytest.mark.slow
def test_moving_tag_is_followed_then_grasped_at_rest():
    world = TrackWorld(Block(x=-10.0, y=235.0))
    m = TrackAndGrasp(world.arm, sim_config(), clock=world.clock)
    m.go()
    _run(world, m, lambda m: m.state == "tracking", 2.0)
    _run(world, m, lambda m: m.error_px and max(map(abs, m.error_px)) < 3.0, 3.0)
    # the block slides at 15 mm/s for 1.2 s; the arm follows it
    world.move_block(15.0, 8.0, until=world.clock.now() + 1.2)
    errors = []
    run(m, world.camera, until=None, max_time=1.2,
        on_step=lambda mm, _f: errors.append(math.hypot(*mm.error_px)))
    assert m.grasps == 0  # never while it moves
    assert max(errors[10:]) < 40.0  # followed: the tag stays near the centre
    rest_t = world.clock.now()
    bx, by = world.block_xy()
    _run(world, m, lambda m: m.grasps == 1, 3.0)
    decided = next(e.t for e in m.log.events if e.trigger == "grasp" and e.kind == "decision")
    assert decided - rest_t < 1.5
    tx, ty, tz = m.target.target_mm
    assert math.hypot(tx - bx, ty - by) < TOL_XY_MM
    assert abs(tz - 20.0) < TOL_Z_MM
    r = run(m, world.camera, until="cycle", max_time=10.0)  # placed, back at the posture
    assert r.ok and m.placed == 1 and m.state == "searching"
    assert world.held is False
    px, py = world.block_xy()
    place = world.arm.kin.forward(sim_config().place)
    assert math.hypot(px - place.x, py - place.y) < 1.0  # carried to the place posture
    assert m.log.states()[-2:] == ["returning", "searching"]


# -- the grasp decision: never while the tag moves, soon after it rests -----------------------
from hal.simtrack import ProjectedCamera, ProjectedVision  # noqa: E402

FPS = 30.0


def _decided_at(m):
    return next((e.t for e in m.log.events if e.kind == "decision" and e.trigger == "grasp"),
                None)


def _world(rng, rendered=False):
    world = TrackWorld(Block(x=float(rng.uniform(-15, 15)), y=float(rng.uniform(225, 255))))
    if rendered:
        return world, world.camera, TrackAndGrasp(world.arm, sim_config(), clock=world.clock)
    cfg = sim_config()
    vision = ProjectedVision(cfg.vision, world, seed=int(rng.integers(1 << 30)))
    m = TrackAndGrasp(world.arm, cfg, clock=world.clock, vision=vision)
    return world, ProjectedCamera(world), m


def _steps(world, camera, m, until_t):
    """Run until clock time ``until_t`` or the first grasp decision."""
    if world.clock.now() < until_t - 1e-9:
        run(m, camera, until=lambda mm: mm.grasps > 0 or mm.now >= until_t - 1e-9)


def _creep(world, m, camera, rng, rest_s, px_s=15.0, seconds=3.0):
    """Slide 1.5 s at 15 mm/s from the start, rest ``rest_s``, then creep at ``px_s`` in the
    image (the tracker's known gap); returns the creep's onset (clock time)."""
    a = rng.uniform(0, 2 * math.pi)
    world.move_block(15 * math.cos(a), 15 * math.sin(a), until=1.5)
    m.go()
    onset = 1.5 + rest_s
    _steps(world, camera, m, onset)
    assert m.grasps == 0  # the rest was too short to decide
    a = rng.uniform(0, 2 * math.pi)
    d = np.array([math.cos(a), math.sin(a), 0.0])
    p = world.tag_points()[:1]
    mm_s = px_s / float(np.linalg.norm(world.project(p + d)[0] - world.project(p)[0]))
    world.move_block(mm_s * d[0], mm_s * d[1])
    _steps(world, camera, m, onset + seconds)
    return onset


@pytest.mark.parametrize("speed", [2.0, 3.5, 6.0, 10.0])
def test_slowly_moving_tag_is_never_decided(speed):
    """A tag moving at 2-10 mm/s from the start is followed but never grasped (projected
    vision, 6 directions x 4 s each)."""
    rng = np.random.default_rng(int(speed * 10))
    for k in range(6):
        world, camera, m = _world(rng)
        a = 2 * math.pi * k / 6 + 0.3
        world.move_block(speed * math.cos(a), speed * math.sin(a))
        m.go()
        _steps(world, camera, m, 4.0)
        assert m.grasps == 0, (speed, k, m.log.reasons("still"))
        assert m.error_px is not None and max(map(abs, m.error_px)) < 5.0  # followed


@pytest.mark.slow
def test_rest_then_creep_is_never_decided():
    """Rest 0.05-0.25 s, then creep at 15 px/s: no decision once the creep has begun (20 runs,
    projected vision)."""
    rng = np.random.default_rng(7)
    for k in range(20):
        world, camera, m = _world(rng)
        onset = _creep(world, m, camera, rng, float(rng.uniform(0.05, 0.25)))
        assert _decided_at(m) is None, (k, onset, m.log.reasons("still"))


@pytest.mark.slow
def test_resting_tag_is_decided_within_half_a_second():
    """After a 15 mm/s slide the tag rests; the decision comes within 0.5 s (median <= 0.4 s,
    every run; 30 runs, projected vision; 100-run figures: benchmarks/bench_track.py) and the
    grasp target is within 1 mm of the block."""
    rng = np.random.default_rng(11)
    times = []
    for _ in range(30):
        world, camera, m = _world(rng)
        a = rng.uniform(0, 2 * math.pi)
        world.move_block(15 * math.cos(a), 15 * math.sin(a), until=2.0)
        m.go()
        _steps(world, camera, m, 2.0)
        assert m.grasps == 0
        bx, by = world.block_xy()
        _steps(world, camera, m, 4.0)
        t = _decided_at(m)
        assert t is not None
        times.append(t - 2.0)
        tx, ty, _ = m.target.target_mm
        assert math.hypot(tx - bx, ty - by) < 1.0
    times.sort()
    assert times[len(times) // 2] <= 0.4 + 1e-6, times  # the median: target 0.5 s
    assert times[-1] <= 0.5 + 1e-6, times  # depth steps while the arm settles do not hold
    # it back (track.py: the axial bound allows for them)


@pytest.mark.slow
def test_rendered_slow_tag_and_creep_never_decided_and_rest_decided_fast():
    """The same with the real renderer and detector (fewer runs: rendering is slow)."""
    rng = np.random.default_rng(5)
    world, camera, m = _world(rng, rendered=True)
    world.move_block(3.0 * math.cos(1.0), 3.0 * math.sin(1.0))
    m.go()
    _steps(world, camera, m, 2.5)
    assert m.grasps == 0
    world, camera, m = _world(rng, rendered=True)
    _creep(world, m, camera, rng, 0.15, seconds=1.2)
    assert _decided_at(m) is None
    world, camera, m = _world(rng, rendered=True)
    world.move_block(12.0, -6.0, until=1.5)
    m.go()
    _steps(world, camera, m, 2.2)
    assert _decided_at(m) is not None and _decided_at(m) - 1.5 <= 0.6


def _latency_run(rng, latency_s, history_s, seconds=4.0):
    """A 15 mm/s slide for 2 s then rest, frames delivered ``latency_s`` after their exposure;
    returns the located points' xy errors while looking (mm, against the block at the
    exposure) and the rest -> decision time (None: undecided)."""
    world = TrackWorld(Block(x=float(rng.uniform(-15, 15)), y=float(rng.uniform(225, 255))),
                       latency_s=latency_s)
    cfg = sim_config(joint_history_s=history_s)
    m = TrackAndGrasp(world.arm, cfg, clock=world.clock,
                      vision=ProjectedVision(cfg.vision, world, seed=int(rng.integers(1 << 30))))
    camera = ProjectedCamera(world)
    a = rng.uniform(0, 2 * math.pi)
    world.move_block(15 * math.cos(a), 15 * math.sin(a), until=2.0)
    m.go()
    errors = []
    while world.clock.now() < seconds and not m.grasps:
        f = camera.read()
        assert world.clock.now() - f.timestamp == pytest.approx(latency_s)
        m.step(f)
        located = m.tag_location
        if located is not None and m.state in ("tracking", "settling", "validating"):
            bx, by = f.truth["block_xy"]
            errors.append(math.hypot(located.arm_mm[0] - bx, located.arm_mm[1] - by))
    t = _decided_at(m)
    return np.array(errors), None if t is None else t - 2.0


def test_frames_late_after_exposure_use_the_joints_at_the_exposure():
    """Frames arrive 50 ms after their exposure while the arm follows a sliding tag: the tag is
    located with the joints interpolated to the exposure (read-backs logged by the machine),
    as accurately as with no latency, and decided after the rest as with no latency plus the
    50 ms; with the joints read at the frame's arrival instead (``joint_history_s=0``) the
    located point is off by the arm's motion meanwhile and the arm-frame stillness fails."""
    rng = np.random.default_rng(13)
    for _ in range(4):
        state = rng.bit_generator.state
        errors, decided = _latency_run(rng, 0.05, 0.5)
        assert np.percentile(errors, 95) < 1.0 and decided is not None
        assert 0.0 <= decided <= 0.5 + 0.05 + 1e-6
        rng.bit_generator.state = state
        late, late_decided = _latency_run(rng, 0.05, 0.0)
        assert np.percentile(late, 95) > 1.5 * np.percentile(errors, 95) + 0.3
        assert late_decided is None or late_decided > decided
