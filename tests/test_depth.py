"""Tests of vision.depth.depth_at on synthetic depth images (fixed seeds)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vision.depth import DepthReading, depth_at


def flat(value=600, shape=(48, 64), dtype=np.uint16):
    return np.full(shape, value, dtype=dtype)


def test_flat_image_reads_its_value():
    reading = depth_at(flat(600), 20.0, 10.0)
    assert reading == DepthReading(mm=600.0, valid=True, radius=1, n_valid=9)


def test_hole_under_centre_grows_to_the_ring_median():
    img = flat(0)
    rng = np.random.default_rng(0)
    img[5:16, 15:26] = rng.integers(700, 800, (11, 11))  # ring values around (20, 10)
    img[7:14, 17:24] = 0  # 7x7 hole: radius 3 sees only zeros
    reading = depth_at(img, 20.0, 10.0, min_valid=5)
    assert reading.valid and reading.radius == 4
    ring = img[6:15, 16:25]
    expected = np.median(ring[ring > 0])
    assert reading.n_valid == int((ring > 0).sum()) == 81 - 49
    assert reading.mm == expected


def test_all_zeros_is_explicitly_invalid():
    reading = depth_at(flat(0), 30.0, 20.0, max_radius=6)
    assert reading == DepthReading(mm=None, valid=False, radius=6, n_valid=0)


def test_too_few_valid_pixels_is_invalid_not_zero():
    img = flat(0)
    img[20, 30] = 500
    assert depth_at(img, 30, 20, min_valid=5, max_radius=3).mm is None
    assert depth_at(img, 30, 20, min_valid=1, max_radius=3).mm == 500.0


def test_float32_metres_and_millimetres():
    metres = flat(0.6125, dtype=np.float32)
    millimetres = flat(612.5, dtype=np.float32)
    assert depth_at(metres, 10, 10, scale_mm=1000.0).mm == pytest.approx(612.5, abs=1e-3)
    assert depth_at(millimetres, 10, 10).mm == pytest.approx(612.5)
    # metres read as mm fall below min_mm: no valid depth, not 0.6 mm
    assert not depth_at(metres, 10, 10).valid


def test_float_nan_inf_and_range_limits_are_invalid():
    img = flat(600.0, dtype=np.float32)
    img[9:12, 9:12] = [[np.nan, np.inf, -np.inf], [0.0, 20000.0, 10.0], [np.nan, 0.0, 600.0]]
    reading = depth_at(img, 10, 10, min_valid=1, start_radius=1)
    assert reading == DepthReading(mm=600.0, valid=True, radius=1, n_valid=1)


def test_median_is_robust_to_outliers():
    rng = np.random.default_rng(42)
    img = (700 + rng.normal(0.0, 2.0, (48, 64))).astype(np.uint16)
    img[8:13, 18:23] = 700
    img[9, 19], img[10, 21], img[12, 22] = 3000, 60, 9000  # flying pixels / multipath
    reading = depth_at(img, 20, 10, start_radius=2, max_radius=2, min_valid=5)
    assert reading.n_valid == 25 and reading.mm == 700.0


def test_pixel_centre_convention_and_clipping_at_the_border():
    img = flat(0)
    img[0, 0] = 111
    img[0, 1] = 222
    assert depth_at(img, 0.49, -0.5, start_radius=0, min_valid=1, max_mm=1000).mm == 111.0
    assert depth_at(img, 0.5, 0.0, start_radius=0, min_valid=1, max_mm=1000).mm == 222.0
    corner = depth_at(flat(600), 63.4, 47.4, min_valid=4)  # bottom-right pixel
    assert (corner.radius, corner.n_valid) == (1, 4)  # window clipped to 2x2
    corner = depth_at(flat(600), 63.4, 47.4, min_valid=5)
    assert (corner.radius, corner.n_valid) == (2, 9)


@pytest.mark.parametrize(("u", "v", "what"), [
    (-0.51, 10, "u"), (63.5, 10, "u"), (10, 47.5, "v"), (10, -3, "v"),
    (math.nan, 10, "u"), (10, math.inf, "v"),
])
def test_bad_coordinates_raise(u, v, what):
    with pytest.raises(ValueError, match=f"^{what}"):
        depth_at(flat(), u, v)


@pytest.mark.parametrize(("image", "match"), [
    (np.zeros((4, 4, 3), np.uint16), "2-D"),
    (np.zeros(16, np.uint16), "2-D"),
    (np.zeros((4, 4), np.int32), "dtype"),
    (np.zeros((4, 4), np.uint8), "dtype"),
])
def test_bad_images_raise(image, match):
    with pytest.raises(ValueError, match=match):
        depth_at(image, 1, 1)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"min_valid": 0}, "min_valid"), ({"start_radius": 5, "max_radius": 2}, "radius"),
    ({"scale_mm": 0.0}, "scale_mm"), ({"scale_mm": math.nan}, "scale_mm"),
    ({"min_mm": 900.0, "max_mm": 100.0}, "min_mm"),
])
def test_bad_parameters_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        depth_at(flat(), 5, 5, **kwargs)
