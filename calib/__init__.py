"""Calibration: camera intrinsics, table calibration, calibration files."""
