"""What the calibration machines share (``armsm.armcal``, ``armsm.handeye``): they visit a
list of poses, and at each one wait for the motion, let the arm settle, then capture frames.
``PoseVisits`` holds the two states' handlers that are the same in both; the machines declare
the states (``moving``, ``settling``, ``capturing``) in their own tables, keep the pose being
visited in ``_current`` and a ``config`` with ``settle_s`` (seconds)."""

from __future__ import annotations

from armsm.core import MachineBase


class PoseVisits(MachineBase):
    """``moving`` ends when the motion finished (``arrived``, naming the pose); ``settling``
    after ``config.settle_s`` seconds in it (``settled``)."""

    def step_moving(self) -> None:
        if self.motion_finished():
            self.fire("arrived", str(self._current))

    def step_settling(self) -> None:
        if self.now - self.entered_at >= self.config.settle_s:
            self.fire("settled")
