"""A camera process on the bus, as a machine the run loop drives (``armsm camera``).

``CameraNode`` publishes each camera frame's tag detections and tracks on
``armsm/<cell>/detections``; with a table calibration it also locates the frame's tags and
bricks in the arm frame (``armsm.perceive.Observation``, the body's ``located`` field), which
is what an arm process with ``--perception bus`` plans from. It has one working state,
``publishing``, plus the ``fault`` and ``stopped`` every machine has; frames come from
``armsm.run.run(node, camera, ...)``. Units: see ``armsm.perceive``.
"""

from __future__ import annotations

import time
from typing import Any, ClassVar

from armsm.bus import Bus
from armsm.bus.link import publish_detections
from armsm.core import EventLog, MachineBase
from armsm.tables import CAMERA
from hal.clock import Clock


class CameraNode(MachineBase):
    """Perceive every frame and publish it on ``bus`` (announced as role ``camera``).

    ``config``: an ``armsm.pick.PickMachineConfig`` (detector, brick colours, brick height);
    ``table``: a ``calib.table.TableCalibration`` to publish located objects too, or None for
    pixels only. ``frames`` counts the frames published."""

    # the tables: armsm/tables.py (CAMERA)
    NAME: ClassVar[str] = CAMERA.NAME
    INITIAL: ClassVar[str] = CAMERA.INITIAL
    STATES: ClassVar[list] = CAMERA.STATES
    TRANSITIONS: ClassVar[list] = CAMERA.TRANSITIONS

    def __init__(self, bus: Bus, config: Any, table: Any = None, *,
                 clock: Clock | None = None, log: EventLog | None = None) -> None:
        super().__init__(clock, log)
        self.bus, self.table = bus, table
        self.frames = 0
        self.result: Any = None  #: the latest frame's ``vision.pipeline.VisionResult``
        self.observation: Any = None  #: its ``armsm.perceive.Observation`` (with a table)
        self.perception = config.perception(table) if table is not None else None
        if self.perception is None:
            from vision.pipeline import VisionStep

            self.vision = VisionStep(config.vision)
        bus.announce("camera")

    def step_publishing(self) -> None:
        f = self.frame
        if f is None:
            return
        t0 = time.perf_counter()
        if self.perception is not None:
            self.observation = obs = self.perception.observe(f)
            self.result = self.perception.last_result
            publish_detections(self.bus, self.result, obs, latency_s=time.perf_counter() - t0)
        else:
            self.result = self.vision.step(f.image, f.timestamp)
            publish_detections(self.bus, self.result, latency_s=time.perf_counter() - t0)
        self.frames += 1

    def summary(self) -> dict[str, Any]:
        """Frames published, whether they were located, and the state."""
        return {"state": self.state, "frames": self.frames, "located": self.table is not None}
