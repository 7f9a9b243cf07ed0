"""Track and grasp in closed loop (``hal.simtrack``): the wrist camera is rendered from the fake
DOFBOT's servo angles every frame, so the arm's moves change what the machine sees. A moving
tag block is followed (the centring error converges) and, once it rests, grasped; the grasp
target is within 2 mm (x, y) and 2 mm (z, the block's middle) of the block's true position."""

from __future__ import annotations

import math

from armsm.track import TrackAndGrasp, sim_config
from hal.simtrack import Block, TrackWorld

TOL_XY_MM, TOL_Z_MM = 2.0, 2.0


def _run(world, machine, until, max_s):
    end = world.clock.now() + max_s
    while world.clock.now() < end:
        machine.step(world.camera.read())
        if until(machine):
            return
    raise AssertionError(f"still in {machine.state} after {max_s} s")


def test_moving_tag_is_followed_then_grasped_at_rest():
    world = TrackWorld(Block(x=-10.0, y=235.0))
    m = TrackAndGrasp(world.arm, sim_config(), clock=world.clock)
    m.go()
    _run(world, m, lambda m: m.state == "tracking", 2.0)
    _run(world, m, lambda m: m.error_px and max(map(abs, m.error_px)) < 3.0, 3.0)
    # the block slides at 15 mm/s for 1.2 s; the arm follows it
    world.move_block(15.0, 8.0, until=world.clock.now() + 1.2)
    errors = []
    moving_until = world.clock.now() + 1.2
    while world.clock.now() < moving_until:
        m.step(world.camera.read())
        errors.append(math.hypot(*m.error_px))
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
    _run(world, m, lambda m: m.placed == 1 and m.state == "searching", 10.0)
    assert world.held is False
    px, py = world.block_xy()
    place = world.arm.kin.forward(sim_config().place)
    assert math.hypot(px - place.x, py - place.y) < 1.0  # carried to the place posture
    assert m.log.states()[-2:] == ["returning", "searching"]
