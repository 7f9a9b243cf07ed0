"""Perception for pick and place, as its own step: one camera frame in, one ``Observation`` out
(the frame's tags and bricks located in the arm frame with the table calibration).

The pick-and-place machine runs it on its own camera's frames, or takes ``Observation``s made
elsewhere — by a camera process on another computer that publishes them on the bus
(``armsm camera``; ``armsm.bus.link.DetectionFeed`` hands them over). Either way the machine
sees the same records, so an arm process needs neither the camera nor its calibration.

Units: mm and degrees in the arm frame (``../shared/reference/frames.md``); ``u``, ``v`` are
pixel-centre image coordinates of the camera that made the observation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from calib.locate import Located, locate_bricks, locate_tracks
from calib.table import CalibrationError, TableCalibration
from vision.bricks import BrickConfig, detect_bricks, tag_exclusions
from vision.pipeline import VisionConfig, VisionStep


class ObservationError(ValueError):
    """An observation document is malformed; the message names the field."""


@dataclass(frozen=True)
class Observation:
    """One frame's objects in the arm frame: ``tags`` (Kalman-smoothed centres, yaw from the
    frame's corners) and ``bricks`` (top centres at the configured brick height); ``t`` is the
    frame's timestamp on the camera's clock (s), ``table_z_mm`` the table plane of the
    calibration that located them, ``size`` the image size (width, height) px; ``age_s``: how
    old it was when handed to the machine (wall-clock seconds from the frame's processing on
    the camera's side to the hand-over; 0 when made in this process), which the pick machine
    bounds (``PickMachineConfig.max_observation_age_s``)."""

    t: float
    tags: tuple[Located, ...]
    bricks: tuple[Located, ...]
    table_z_mm: float
    size: tuple[int, int]
    age_s: float = 0.0

    def as_dict(self) -> dict:
        """The JSON form (the ``located`` field of a bus ``detections`` body)."""
        return {"t": self.t, "table_z_mm": self.table_z_mm, "size": list(self.size),
                "tags": [_plain(o) for o in self.tags],
                "bricks": [_plain(o) for o in self.bricks]}

    @classmethod
    def from_dict(cls, doc: Any) -> Observation:
        """The observation in ``doc`` (``as_dict``'s form); ``ObservationError`` names what is
        wrong."""
        if not isinstance(doc, dict):
            raise ObservationError("observation: not an object")
        t = _number(doc, "t")
        table_z = _number(doc, "table_z_mm")
        size = doc.get("size")
        if (not isinstance(size, list) or len(size) != 2
                or not all(isinstance(s, int) and not isinstance(s, bool) and s > 0
                           for s in size)):
            raise ObservationError(f"observation: size {size!r} is not [width, height] px")
        tags = tuple(_located(o, "tag", i) for i, o in enumerate(_list(doc, "tags")))
        bricks = tuple(_located(o, "brick", i) for i, o in enumerate(_list(doc, "bricks")))
        return cls(t, tags, bricks, table_z, (size[0], size[1]))


def _plain(o: Located) -> dict:
    d = o.as_dict()
    if not math.isfinite(d["yaw_deg"]):
        d["yaw_deg"] = None  # JSON has no NaN: a tag seen without corners
    return d


def _number(doc: dict, name: str, where: str = "observation") -> float:
    v = doc.get(name)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ObservationError(f"{where}: {name} {v!r} is not a finite number")
    return float(v)


def _list(doc: dict, name: str) -> list:
    v = doc.get(name)
    if not isinstance(v, list):
        raise ObservationError(f"observation: {name} is not a list")
    return v


def _located(o: Any, kind: str, i: int) -> Located:
    where = f"observation {kind}s[{i}]"
    if not isinstance(o, dict):
        raise ObservationError(f"{where}: not an object")
    x, y, z, u, v = (_number(o, k, where) for k in ("x_mm", "y_mm", "z_mm", "u", "v"))
    yaw = o.get("yaw_deg")
    if yaw is None and kind == "tag":  # a tag seen without corners: yaw unknown
        yaw = math.nan
    elif isinstance(yaw, bool) or not isinstance(yaw, (int, float)):
        raise ObservationError(f"{where}: yaw_deg {yaw!r} is not a number")
    if kind == "tag":
        tag_id = o.get("id")
        if isinstance(tag_id, bool) or not isinstance(tag_id, int):
            raise ObservationError(f"{where}: id {tag_id!r} is not an integer")
        return Located("tag", x, y, z, float(yaw), u, v, id=tag_id)
    color = o.get("color")
    if not isinstance(color, str) or not color:
        raise ObservationError(f"{where}: color {color!r} is not a name")
    size = [_number(o, k, where) if o.get(k) is not None else None
            for k in ("length_mm", "width_mm")]
    return Located("brick", x, y, z, float(yaw), u, v, color=color, length_mm=size[0],
                   width_mm=size[1])


@dataclass
class _Track:
    id: int
    center: tuple[float, float]


class TablePerception:
    """Frames of a fixed camera over the table -> ``Observation``s: tag detection and Kalman
    tracks (``vision``), brick detection (``bricks``, tags masked out), both located with
    ``table`` (brick tops ``brick_height_mm`` above the table). Holds the tracks between frames:
    ``reset()`` before a new look at the table."""

    def __init__(self, table: TableCalibration, vision: VisionConfig, bricks: BrickConfig,
                 brick_height_mm: float) -> None:
        if brick_height_mm and not table.maps_heights:
            raise CalibrationError(
                f"this {table.method} table calibration maps the table plane only, so brick "
                f"tops {brick_height_mm:g} mm above it cannot be located: calibrate the table "
                "with the camera intrinsics (armsm calibrate table ... --camera camera.yaml)")
        self.table, self.bricks_config = table, bricks
        self.brick_height_mm = brick_height_mm
        self.vision = VisionStep(vision)
        self.last_result = None  #: the ``VisionResult`` of the latest frame

    def reset(self) -> None:
        """Forget the tracks."""
        self.vision.reset()

    def observe(self, frame: Any) -> Observation:
        """One ``hal.camera.CameraFrame`` located. Raises ``CalibrationError`` when the frame's
        size is not the calibration's."""
        self.table.check_image_size(frame.size)
        res = self.vision.step(frame.image, frame.timestamp)
        self.last_result = res
        corners = {d.id: d.corners for d in res.detections}
        tracks = [_Track(t.tag_id, t.center) for t in res.tracks if t.tag_id in corners]
        tags = locate_tracks(self.table, tracks, corners)
        found = detect_bricks(frame.image, self.bricks_config, tag_exclusions(res.detections))
        bricks = locate_bricks(self.table, found, self.brick_height_mm)
        return Observation(float(frame.timestamp), tuple(tags), tuple(bricks),
                           float(self.table.table_z_mm), tuple(frame.size))
