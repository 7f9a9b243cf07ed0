"""The camera preview (``armsm view --camera URI``): a machine with one working state that
finds the tags in every frame — and, with a table calibration, the tags and bricks in the arm
frame (mm) — for a person aiming a camera. It moves no arm; the run loop drives it like any
machine, and a view shows what it found (``armsm.view.annotate.camera_overlay``)."""

from __future__ import annotations

from typing import Any, ClassVar

from armsm.core import EventLog, MachineBase
from armsm.tables import PREVIEW
from hal.clock import Clock


class Preview(MachineBase):
    """Perceive every frame. ``config``: an ``armsm.pick.PickMachineConfig`` (detector, brick
    colours); ``table``: a ``calib.table.TableCalibration`` to locate tags and bricks in the arm
    frame, or None for tags in pixels only. ``frames`` counts the frames seen, ``result`` and
    ``observation`` hold the latest frame's."""

    # the tables: armsm/tables.py (PREVIEW)
    NAME: ClassVar[str] = PREVIEW.NAME
    INITIAL: ClassVar[str] = PREVIEW.INITIAL
    STATES: ClassVar[list] = PREVIEW.STATES
    TRANSITIONS: ClassVar[list] = PREVIEW.TRANSITIONS

    def __init__(self, config: Any, table: Any = None, *, clock: Clock | None = None,
                 log: EventLog | None = None) -> None:
        super().__init__(clock, log)
        self.table = table
        self.frames = 0
        self.result: Any = None
        self.observation: Any = None
        self.perception = config.perception(table) if table is not None else None
        if self.perception is None:
            from vision.pipeline import VisionStep

            self.vision = VisionStep(config.vision)

    def step_previewing(self) -> None:
        f = self.frame
        if f is None:
            return
        if self.perception is not None:
            self.observation = self.perception.observe(f)
            self.result = self.perception.last_result
        else:
            self.result = self.vision.step(f.image, f.timestamp)
        self.frames += 1

    def summary(self) -> dict[str, Any]:
        """Frames seen, tags in the latest, and whether they were located."""
        tags = [] if self.result is None else sorted(
            {int(d.id) for d in self.result.detections})
        return {"state": self.state, "frames": self.frames, "tags": tags,
                "located": self.table is not None}
