"""hal.movecache: a move whose path an arm checked is not checked again when it starts, and
nothing else is let through unchecked."""

from __future__ import annotations

import pytest

from hal.dobot.kinematics import MagicianKinematics
from hal.errors import UnreachableError
from hal.fake import FakeArm
from hal.movecache import CheckedMoves


def test_covers_the_same_move_to_its_tolerance_only():
    c = CheckedMoves(tol=1e-6)
    c.remember((200.0, 0.0, 50.0, 0.0), (200.0, 0.0, 0.0, 0.0), "movl")
    assert c.covers((200.0 + 1e-9, 0.0, 50.0, 0.0), (200, 0, 0, 0), "movl")
    assert not c.covers((200.0 + 1e-3, 0.0, 50.0, 0.0), (200, 0, 0, 0), "movl")
    assert not c.covers((200.0, 0.0, 50.0, 0.0), (200, 0, 0, 0), "jump")  # another mode
    assert not c.covers((200.0, 0.0, 50.0, 0.0), (200, 0, 1e-9, 0), "movl")  # another target


def test_forgets_for_another_owner_and_keeps_the_most_recent():
    kin, other = object(), object()
    c = CheckedMoves(size=2)
    c.valid_for(kin, 20.0)
    for i in range(3):
        c.remember((0, 0, 0, 0), (i, 0, 0, 0), "movl")
    assert len(c) == 2 and not c.covers((0, 0, 0, 0), (0, 0, 0, 0), "movl")
    c.valid_for(kin, 20.0)
    assert len(c) == 2
    c.valid_for(kin, 30.0)  # another jump height
    assert len(c) == 0
    c.remember((0, 0, 0, 0), (1, 0, 0, 0), "movl")
    c.valid_for(other, 30.0)
    assert len(c) == 0


class CountingKinematics(MagicianKinematics):
    """The Magician's kinematics, counting the path checks."""

    def check_path(self, *args, **kwargs):
        object.__setattr__(self, "paths", getattr(self, "paths", 0) + 1)
        return super().check_path(*args, **kwargs)


def test_fake_arm_does_not_check_a_planned_line_twice():
    arm = FakeArm(kin=CountingKinematics(tool_mm=(59.7, 0.0, 0.0)))
    p = arm.pose()
    start, target = (p.x, p.y, p.z, p.r), (p.x, p.y, p.z - 40.0, p.r)
    arm.check_move(start, target, "movl")
    assert arm.kin.paths == 1
    arm.wait(arm.move_to(*target, mode="movl"))
    assert arm.kin.paths == 1  # the planned move: checked once
    arm.wait(arm.move_to(*start, mode="movl"))
    assert arm.kin.paths == 2  # a move nobody checked: checked on the way in


def test_fake_arm_still_refuses_an_unchecked_line_out_of_reach():
    arm = FakeArm()
    near, far = (140.0, -100.0, -60.0, 0.0), (140.0, 100.0, -60.0, 0.0)
    arm.check_target(*far)  # both ends are reachable; the line between dips too near the base
    arm.wait(arm.move_to(*near, mode="movj"))
    arm.check_move((200.0, 0.0, -60.0, 0.0), far, "movl")  # the same target from elsewhere
    with pytest.raises(UnreachableError, match="mm along"):
        arm.check_move(near, far, "movl")
    with pytest.raises(UnreachableError, match="mm along"):
        arm.move_to(*far, mode="movl")
    assert arm.pose().x == pytest.approx(near[0]) and arm.pose().y == pytest.approx(near[1])
