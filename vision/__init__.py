"""Vision: AprilTag detection, Kalman tag tracks, depth and bricks.

Pure functions and small classes over numpy arrays; no I/O.
"""
