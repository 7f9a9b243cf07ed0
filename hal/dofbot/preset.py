"""The DOFBOT Pro track-and-grasp preset: the seed's numbers (AprilTag follow-and-grasp), in the
project's units (mm, degrees, seconds, pixels), each with its source.

Sources: ``S`` = the seed document (``shared/seeds/000_f451b9ffeb394ba1.txt``, Yahboom's
"AprilTag Tracking and Grasping" page with apriltag_follow.py and Dofbot_Track.py);
``R`` = ``shared/reference/dofbot.md`` (facts from the public copies of the vendor code,
chrisantuseze/dofbot-controller and Xiaochen98/robot_arm_ros2). The vendor's metres are
converted to millimetres here. Servo angles are the vendor's (deg, servo 6 = gripper).

Where the seed document and the public code differ, the seed's value is the default and the
other is kept in a ``*_public`` field.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from hal.dofbot.kinematics import SEED_HAND_EYE_T_MM, URDF_HAND_EYE_T_MM, hand_eye_matrix


@dataclass(frozen=True)
class CameraPreset:
    """Orbbec DaBai DCW2 colour intrinsics at 640x480 (R: Dofbot_Track's camera matrix), pixels;
    distortion is not used by the vendor (zeros)."""

    width: int = 640
    height: int = 480
    fx: float = 477.574
    fy: float = 477.557
    cx: float = 319.382
    cy: float = 238.641
    depth_units: str = "mm in a 32FC1 image"  #: R/S: encoding[1] = 32FC1, value / 1000 = m
    depth_none: float = 0.0  #: R/S: 0 means "no depth"
    sync_slop_s: float = 0.5  #: S: ApproximateTimeSynchronizer slop

    def matrix(self) -> np.ndarray:
        """3x3 intrinsic matrix (pixels)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class HandEyePreset:
    """Camera optical frame in the gripping-point frame (R/S: EndToCamMat): R = Rx(rx_deg),
    t in mm. ``t_urdf_mm``: the other vendor nodes' value, matching the URDF camera joint."""

    rx_deg: float = -90.0
    t_mm: tuple[float, float, float] = SEED_HAND_EYE_T_MM  #: R: (0, -0.090, 0.050) m
    t_urdf_mm: tuple[float, float, float] = URDF_HAND_EYE_T_MM  #: R: (0, -0.099, 0.049) m

    def matrix(self) -> np.ndarray:
        """4x4 transform (mm) for ``DofbotKinematics.camera_matrix(..., hand_eye=...)``."""
        return hand_eye_matrix(self.rx_deg, self.t_mm)


@dataclass(frozen=True)
class DetectorPreset:
    """dt_apriltags Detector settings (S: apriltag_follow.__init__; R)."""

    family: str = "tag36h11"
    nthreads: int = 8
    quad_decimate: float = 2.0
    quad_sigma: float = 0.0
    refine_edges: int = 1
    decode_sharpening: float = 0.25
    tag_size_mm: float = 25.0  #: S/R: detect(..., 0.025); the seed's block is 40 mm x 40 mm
    pick: str = "lowest id"  #: S: tags sorted by tag_id, tags[0] used


@dataclass(frozen=True)
class TrackerPreset:
    """Centering and the two pixel PIDs (R: Dofbot_Track.XY_track).

    x error drives servo 1 only (about 90 + out/10); y error drives servos 2-4 coupled
    (s = 45 + out/10; servo2 = 120 + s, servo3 = s / 4.5, servo4 = s / 3); servo 5 = 90,
    servo 6 = 30. Each PID output goes through a first-order filter."""

    image_centre_px: tuple[float, float] = (320.0, 240.0)  #: S: abs(center_x - 320) ...
    centre_tol_px: float = 2.0  #: S (the public code: 10)
    centred_frames: int = 50  #: S (the public code: 10); off-centre frames reset the count
    centre_tol_px_public: float = 10.0  #: R
    centred_frames_public: int = 10  #: R
    kp: float = 0.25  #: R
    ki: float = 0.1  #: R
    kd: float = 0.05  #: R
    servo1_base: float = 90.0  #: R: servo1 = 90 + out_x / 10
    out_scale: float = 0.1  #: R: the "/ 10" on both PID outputs
    s_base: float = 45.0  #: R: s = 45 + out_y / 10
    servo2_base: float = 120.0  #: R: servo2 = 120 + s
    servo3_div: float = 4.5  #: R: servo3 = s / 4.5
    servo4_div: float = 3.0  #: R: servo4 = s / 3


@dataclass(frozen=True)
class GraspPreset:
    """From a centred tag to the grasp (S: Clamping; R).

    Camera point from pixel + depth with ``CameraPreset``; to the gripping-point frame with
    ``HandEyePreset``; to the arm frame with FK; then ``offset_mm`` is added and z gets
    ``z + (hypot(x, y) - z_ref_radius_mm) * z_gain`` (R). Grasp only when
    ``distance_mm[0] < hypot(x, y) < distance_mm[1]`` (S/R: 0.18 < dist < 0.30 m), else
    "too far or too close". The IK answer is then sent with servo 4 capped at
    ``servo4_cap``, servo 5 = ``servo5`` and servo 6 = ``servo6`` (S)."""

    offset_mm: tuple[float, float, float] = (-11.0, -3.9, -41.4)  #: R: one unit's calibration
    offset_other_mm: tuple[float, float, float] = (-11.5, 8.4, -6.6)  #: R: another unit's
    z_ref_radius_mm: float = 181.0  #: R: (hypot(x, y) - 0.181) * 0.2
    z_gain: float = 0.2  #: R
    distance_mm: tuple[float, float] = (180.0, 300.0)  #: S/R, both exclusive
    servo4_cap: float = 90.0  #: S: if joint4 > 90: 90
    servo5: float = 90.0  #: S
    servo6: float = 30.0  #: S
    buzzer_s: float = 1.0  #: R: the buzzer sounds once (1 s) before the grasp
    lift_servo2: float = 120.0  #: R: lift after closing the gripper
    after_release_servo2: float = 90.0  #: R
    vendor_settle_s: tuple[float, float] = (2.5, 3.5)  #: R/S: the vendor's fixed sleeps


@dataclass(frozen=True)
class WristFromTagPreset:
    """Servo 5 from the tag's in-image angle a = atan2 of (corner[0] - centre), degrees.

    Seed code (S): c = |a| - 45 if |a| > 90 else |a|; servo5 = 2c, minus 90 if over 135.
    The reference (R) reads the seed as c = |a| - 90 for |a| > 90; the public code (R) sets
    servo5 = 90 if 40 < c < 50 else c + 40. Recorded here, not implemented."""

    seed_fold_deg: float = 45.0  #: S: abs(angle_degrees) - 45
    reference_fold_deg: float = 90.0  #: R
    gain: float = 2.0  #: S
    wrap_above_deg: float = 135.0  #: S
    wrap_by_deg: float = 90.0  #: S


@dataclass(frozen=True)
class DofbotTrackPreset:
    """Everything the DOFBOT Pro AprilTag follow-and-grasp needs; ``as_dict()`` for files/JSON.

    Postures are six servo angles (deg) as the vendor writes them (R/S): ``follow`` (the
    tracking start and the return after placing), ``detect`` (detect/calibrate), ``place``.
    Gripper angles (servo 6): open 30, grasp 125, release 90 (R/S)."""

    camera: CameraPreset = field(default_factory=CameraPreset)
    hand_eye: HandEyePreset = field(default_factory=HandEyePreset)
    detector: DetectorPreset = field(default_factory=DetectorPreset)
    tracker: TrackerPreset = field(default_factory=TrackerPreset)
    grasp: GraspPreset = field(default_factory=GraspPreset)
    wrist_from_tag: WristFromTagPreset = field(default_factory=WristFromTagPreset)
    follow: tuple[float, ...] = (90.0, 150.0, 12.0, 20.0, 90.0, 30.0)  #: R
    detect: tuple[float, ...] = (90.0, 120.0, 0.0, 0.0, 90.0, 30.0)  #: R
    place: tuple[float, ...] = (130.0, 55.0, 34.0, 16.0, 90.0, 125.0)  #: R
    gripper_open: float = 30.0  #: R/S
    gripper_grasp: float = 125.0  #: R/S
    gripper_release: float = 90.0  #: R/S
    arm_uri: str = "dofbot+i2c:///dev/i2c-7?addr=0x15"  #: R: bus 7 on Jetson Orin, 0x15

    def as_dict(self) -> dict:
        """Plain data (tuples as lists), keys as the field names."""
        return _lists(asdict(self))


def _lists(value):
    if isinstance(value, dict):
        return {k: _lists(v) for k, v in value.items()}
    if isinstance(value, (tuple, list)):
        return [_lists(v) for v in value]
    return value


DOFBOT_PRO_TRACK = DofbotTrackPreset()
