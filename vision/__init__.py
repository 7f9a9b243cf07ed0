"""Vision: AprilTag detection, Kalman tag tracks, depth and bricks. Pure functions over numpy arrays."""
