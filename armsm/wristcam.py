"""The DOFBOT wrist camera's geometry for the track machine (``armsm.track``): where the camera
is at given servo angles (FK + the hand-eye transform) and where an arm-frame point appears in
its image (pinhole, undistorted intrinsics).

A camera pose is a ``(rotation, origin)`` pair of plain floats: the optical frame's axes as the
columns of the 3 x 3 rotation (x right, y down, z along the view, OpenCV), expressed in the arm
frame (the DOFBOT's: +y front, z up), and its origin in mm there. Plain floats, not numpy: a
pose is taken several times a frame, where numpy's per-call overhead would dominate.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hal.dofbot.kinematics import DofbotKinematics, camera_pose, hand_eye_matrix, hand_eye_pair

#: a camera pose: (rotation rows ((r00, r01, r02), ...), origin (x, y, z) mm), arm frame
Pose = tuple[tuple[tuple[float, float, float], ...], tuple[float, float, float]]


class WristCamera:
    """The wrist camera on the arm ``kin`` (``DofbotKinematics`` or a subclass): the hand-eye
    transform from the gripping-point frame to the optical frame (rotation about x by
    ``hand_eye_rx_deg``, translation ``hand_eye_t_mm``) and the intrinsics ``camera``
    (fx, fy, cx, cy px)."""

    def __init__(self, kin: DofbotKinematics, hand_eye_rx_deg: float,
                 hand_eye_t_mm: Sequence[float], camera: Sequence[float],
                 hand_eye: np.ndarray | None = None) -> None:
        self.kin = kin
        #: the hand-eye transform (4 x 4, mm; ``hand_eye`` when given, replacing the two
        #: numbers) and the same as a plain-float pair
        self.hand_eye = hand_eye_matrix(hand_eye_rx_deg, tuple(hand_eye_t_mm)) \
            if hand_eye is None else np.array(hand_eye, dtype=float)
        self.hand_eye_pair = hand_eye_pair(self.hand_eye)
        self.intrinsics = tuple(float(v) for v in camera)

    def pose(self, servos: Sequence[float]) -> Pose:
        """The optical frame at servo angles ``servos`` (deg): the closed-form FK
        (``hal.dofbot.kinematics.camera_pose``) for the DOFBOT model, else the kinematics'
        own ``camera_matrix`` (a subclass that overrides it, e.g. a recalibrated arm)."""
        if type(self.kin).camera_matrix is DofbotKinematics.camera_matrix:
            return camera_pose(servos, self.hand_eye_pair)
        return hand_eye_pair(self.kin.camera_matrix(servos, self.hand_eye))

    def project(self, p: Sequence[float], pose: Pose) -> tuple[float, float]:
        """Pixel (u, v) of the arm-frame point ``p`` (mm) for the camera ``pose``; no check
        that it lies in front of the camera."""
        fx, fy, cx, cy = self.intrinsics
        r, o = pose
        d0, d1, d2 = p[0] - o[0], p[1] - o[1], p[2] - o[2]
        x = r[0][0] * d0 + r[1][0] * d1 + r[2][0] * d2
        y = r[0][1] * d0 + r[1][1] * d1 + r[2][1] * d2
        z = r[0][2] * d0 + r[1][2] * d1 + r[2][2] * d2
        return fx * x / z + cx, fy * y / z + cy


def optical_axis(pose: Pose) -> tuple[float, float, float]:
    """The camera's viewing direction (unit, arm frame): the rotation's third column."""
    r = pose[0]
    return r[0][2], r[1][2], r[2][2]
