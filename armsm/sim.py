"""The closed-loop simulators as an application sees them: the bundled scenes, the table
calibration of a simulated table (made as ``armsm calibrate table`` makes one: the scene's tags
are the layout, the simulated camera's intrinsics are known), and the simulator's truth
scoring of a pick run.

``BUNDLED_SCENE`` is the seed's table (``armsm/scenes/table.yaml``); its calibration ships
beside it as ``BUNDLED_TABLE`` (``armsm/scenes/table.calibration.yaml``), written by
``armsm sim table -o armsm/scenes/table.calibration.yaml``, so that a program written for a
real cell runs unchanged on ``sim://`` URIs with ``load_table(BUNDLED_TABLE)``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from calib.table import TableCalibration

SCENES = Path(__file__).resolve().parent / "scenes"
BUNDLED_SCENE = SCENES / "table.yaml"
BUNDLED_TABLE = SCENES / "table.calibration.yaml"


def calibrate_world(world: Any, frame: Any = None) -> TableCalibration:
    """The projective table calibration of ``world`` (a ``hal.simworld.SimWorld``) from
    ``frame`` (default: the world camera's next frame): its scene's tags are the layout (arm
    frame, mm) and the simulated camera's intrinsics are the camera model."""
    import numpy as np

    from calib.files import CameraModel
    from calib.table import Layout, LayoutTag, calibrate_table
    from vision.detect import DetectorConfig, TagDetector

    if frame is None:
        frame = world.camera.read()
    scene, cm = world.scene, world.camera_model
    layout = Layout({t.id: LayoutTag(t.id, t.x_mm, t.y_mm, t.yaw_deg, t.size_mm)
                     for t in scene.tags}, table_z_mm=scene.table_z_mm)
    dets = TagDetector(DetectorConfig(quad_decimate=1.0)).detect(frame.image)
    camera = CameraModel(cm.K, np.asarray(cm.dist, float), cm.width, cm.height,
                         distortion_model=cm.distortion_model)
    return calibrate_table(dets, layout, frame.size, camera=camera)


def bricks_on_their_tags(world: Any, drop_tags: dict[str, int], tol_mm: float = 3.0) -> int:
    """Bricks of ``world``'s scene whose centre lies within ``tol_mm`` of the drop tag of their
    colour (``drop_tags``: colour -> tag id), by the simulator's truth."""
    tags = {t.id: t for t in world.scene.tags}
    n = 0
    for b in world.scene.bricks:
        tag = tags.get(drop_tags.get(b.color, -1))
        if tag is not None and math.hypot(b.x_mm - tag.x_mm, b.y_mm - tag.y_mm) <= tol_mm:
            n += 1
    return n
