"""calib.locate maps a frame's pixels in one call: the same positions, yaws and sizes as
mapping each point alone, to 1e-9 mm (and 1e-9 deg), with every kind of table calibration."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from armsm.sim import BUNDLED_SCENE, calibrate_world
from calib.files import CameraModel
from calib.locate import locate_bricks, locate_tags, locate_tracks
from calib.table import ProjectiveCalibration, SeedCalibration
from hal.simworld import world_from_file


def _projective_with_distortion() -> ProjectiveCalibration:
    cal = calibrate_world(world_from_file(BUNDLED_SCENE))
    k = cal.camera.camera_matrix
    lens = CameraModel(k, np.array([-0.25, 0.08, 0.001, -0.001, 0.0]), *cal.image_size)
    return ProjectiveCalibration(cal.image_size, cal.table_z_mm, cal.layout, H=cal.H,
                                 camera=lens, R_wc=cal.R_wc, t_wc=cal.t_wc)


def _calibrations():
    sim = calibrate_world(world_from_file(BUNDLED_SCENE))
    yield "projective + pose", sim, 15.0
    yield "projective + distortion", _projective_with_distortion(), 15.0
    yield "homography only", ProjectiveCalibration(sim.image_size, sim.table_z_mm, sim.layout,
                                                   H=sim.H), 0.0
    yield "seed", SeedCalibration(sim.image_size, sim.table_z_mm, sim.layout,
                                  origin_px=(320.0, 240.0), origin_mm=(200.0, 0.0),
                                  mm_per_px=0.6, dilation=(1.01, 0.99)), 0.0


def _square(rng, c, half):
    a = rng.uniform(0, 2 * math.pi)
    return [(c[0] + half * math.cos(a + q * math.pi / 2),
             c[1] + half * math.sin(a + q * math.pi / 2)) for q in range(4)]


def _objects(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    tags, bricks = [], []
    for i in range(n):
        c = (float(rng.uniform(80, 560)), float(rng.uniform(60, 420)))
        tags.append(SimpleNamespace(id=i, center=c, corners=np.array(_square(rng, c, 12.0))))
        c = (float(rng.uniform(80, 560)), float(rng.uniform(60, 420)))
        box = np.array(_square(rng, c, 20.0))
        box[2:] += (box[2:] - c) * 0.6  # not square: a long and a short side
        bricks.append(SimpleNamespace(color="red", center=c, box=box))
    return tags, bricks


def _one_at_a_time_tag(cal, d, h, corners):
    (x, y), = cal.pixel_to_table([d.center], h)
    return x, y, (cal.yaw_deg(corners, h) if corners is not None else math.nan)


def _one_at_a_time_brick(cal, b, h):
    (x, y), = cal.pixel_to_table([b.center], h)
    box = np.vstack([cal.pixel_to_table([p], h) for p in b.box])  # each corner alone
    e1, e2 = box[1] - box[0], box[2] - box[1]
    n1, n2 = float(np.hypot(*e1)), float(np.hypot(*e2))
    long_edge = e1 if n1 >= n2 else e2
    return x, y, math.degrees(math.atan2(long_edge[1], long_edge[0])) % 180.0, max(n1, n2), \
        min(n1, n2)


@pytest.mark.parametrize("name,cal,h", list(_calibrations()), ids=lambda v: v
                         if isinstance(v, str) else "")
def test_batched_locating_matches_point_by_point(name, cal, h):
    tags, bricks = _objects(20)
    for got, d in zip(locate_tags(cal, tags), tags, strict=True):
        x, y, yaw = _one_at_a_time_tag(cal, d, 0.0, d.corners)
        assert abs(got.x_mm - x) <= 1e-9 and abs(got.y_mm - y) <= 1e-9
        assert abs(got.yaw_deg - yaw) <= 1e-9
        assert (got.id, got.u, got.v) == (d.id, d.center[0], d.center[1])
    corners = {d.id: d.corners for d in tags[::2]}  # half the tracks have corners
    for got, d in zip(locate_tracks(cal, tags, corners), tags, strict=True):
        x, y, yaw = _one_at_a_time_tag(cal, d, 0.0, corners.get(d.id))
        assert abs(got.x_mm - x) <= 1e-9 and abs(got.y_mm - y) <= 1e-9
        assert (math.isnan(yaw) and math.isnan(got.yaw_deg)) or abs(got.yaw_deg - yaw) <= 1e-9
    for got, b in zip(locate_bricks(cal, bricks, h), bricks, strict=True):
        x, y, yaw, length, width = _one_at_a_time_brick(cal, b, h)
        assert abs(got.x_mm - x) <= 1e-9 and abs(got.y_mm - y) <= 1e-9
        assert abs(got.yaw_deg - yaw) <= 1e-9
        assert abs(got.length_mm - length) <= 1e-9 and abs(got.width_mm - width) <= 1e-9
        assert got.z_mm == cal.table_z_mm + h and got.color == "red"


def test_nothing_to_locate_and_bad_pixels():
    cal = calibrate_world(world_from_file(BUNDLED_SCENE))
    assert locate_tags(cal, []) == [] and locate_tracks(cal, []) == []
    assert locate_bricks(cal, [], 15.0) == []
    tags, _ = _objects(3)
    tags[1].center = (math.nan, 10.0)
    with pytest.raises(ValueError, match="finite"):
        locate_tags(cal, tags)
