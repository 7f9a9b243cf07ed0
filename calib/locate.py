"""Locate tags and bricks in the arm frame with a table calibration.

Input are vision results (tag detections, tag tracks, brick detections: anything with the
attributes used below), output are plain ``Located`` records in millimetres and degrees in the
arm frame. Tags lie flat at ``tag_height_mm`` above the table; brick tops at ``height_mm``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass

import numpy as np

from calib.table import TableCalibration, tag_yaws_deg


@dataclass(frozen=True)
class Located:
    """An object's arm-frame position (mm) and yaw (deg, CCW from above, from arm +x), with the
    pixel it was seen at. Tags have an ``id``; bricks a ``color`` (yaw of a brick is its long
    side's direction, in [0, 180)) and the size of their blob on the top plane, ``length_mm`` x
    ``width_mm`` (long x short side; side faces seen off-axis add a few mm)."""

    kind: str
    x_mm: float
    y_mm: float
    z_mm: float
    yaw_deg: float
    u: float
    v: float
    id: int | None = None
    color: str | None = None
    length_mm: float | None = None
    width_mm: float | None = None

    def as_dict(self) -> dict:
        """A JSON-ready dict: numbers rounded to 0.001; an unknown value (a track's yaw without
        corners: NaN) is None, so the JSON is valid (no ``NaN``)."""
        d = {k: v for k, v in asdict(self).items() if v is not None}
        for k in ("x_mm", "y_mm", "z_mm", "yaw_deg", "u", "v", "length_mm", "width_mm"):
            if k in d:
                d[k] = round(float(d[k]), 3) if math.isfinite(d[k]) else None
        return d


def _mapped(cal: TableCalibration, centres: list, quads: list, height_mm: float
            ) -> tuple[np.ndarray, np.ndarray]:
    """``centres`` (N pixels) and ``quads`` (M x 4 pixels: tag corners, brick boxes; pixel
    centre) mapped to the table (N x 2 and M x 4 x 2 mm) with one ``pixel_to_table`` call for
    them all (a call costs about as much for 1 point as for 100)."""
    c = np.asarray(centres, float).reshape(-1, 2)
    q = np.asarray(quads, float).reshape(-1, 4, 2)
    if not len(c) and not len(q):
        return c, q
    mapped = cal.pixel_to_table(np.concatenate([c, q.reshape(-1, 2)]), height_mm)
    return mapped[:len(c)], mapped[len(c):].reshape(-1, 4, 2)


def locate_tags(cal: TableCalibration, detections: Iterable, tag_height_mm: float = 0.0
                ) -> list[Located]:
    """Arm-frame position and yaw of each tag detection (``id``, ``center``, ``corners``); all
    the pixels are mapped at once."""
    dets = list(detections)
    xy, quads = _mapped(cal, [d.center for d in dets],
                        [np.asarray(d.corners, float)[:4] for d in dets], tag_height_mm)
    z = cal.table_z_mm + tag_height_mm
    return [Located("tag", float(x), float(y), z, float(yaw), float(d.center[0]),
                    float(d.center[1]), id=int(d.id))
            for d, (x, y), yaw in zip(dets, xy.tolist(), tag_yaws_deg(quads).tolist(),
                                      strict=True)]


def locate_tracks(cal: TableCalibration, tracks: Iterable, corners_by_id: dict | None = None,
                  tag_height_mm: float = 0.0) -> list[Located]:
    """Like ``locate_tags`` for Kalman tag tracks (smoothed ``center``); the yaw comes from the
    latest corners of the same id in ``corners_by_id`` when given, else NaN. All the pixels
    are mapped at once."""
    tracks = list(tracks)
    by_id = corners_by_id or {}
    seen = [t for t in tracks if by_id.get(t.id) is not None]
    xy, quads = _mapped(cal, [t.center for t in tracks],
                        [np.asarray(by_id[t.id], float)[:4] for t in seen], tag_height_mm)
    yaws = dict(zip([id(t) for t in seen], tag_yaws_deg(quads).tolist(), strict=True))
    z = cal.table_z_mm + tag_height_mm
    return [Located("tag", float(x), float(y), z, yaws.get(id(t), math.nan), float(t.center[0]),
                    float(t.center[1]), id=int(t.id))
            for t, (x, y) in zip(tracks, xy.tolist(), strict=True)]


def locate_bricks(cal: TableCalibration, bricks: Iterable, height_mm: float = 0.0
                  ) -> list[Located]:
    """Arm-frame top-centre position and long-side yaw of each brick detection (``color``,
    ``center``, ``box``: its 4 corners in order around the box), with the top at
    ``height_mm``; all the pixels are mapped at once."""
    bricks = list(bricks)
    xy, box = _mapped(cal, [b.center for b in bricks],
                      [np.asarray(b.box, float) for b in bricks], height_mm)
    e1, e2 = box[:, 1] - box[:, 0], box[:, 2] - box[:, 1]
    n1, n2 = np.hypot(e1[:, 0], e1[:, 1]), np.hypot(e2[:, 0], e2[:, 1])
    edge = np.where((n1 >= n2)[:, None], e1, e2)
    yaw = np.degrees(np.arctan2(edge[:, 1], edge[:, 0])) % 180.0
    z = cal.table_z_mm + height_mm
    return [Located("brick", float(x), float(y), z, a, float(b.center[0]), float(b.center[1]),
                    color=str(b.color), length_mm=max(p, q), width_mm=min(p, q))
            for b, (x, y), a, p, q in zip(bricks, xy.tolist(), yaw.tolist(), n1.tolist(),
                                          n2.tolist(), strict=True)]
