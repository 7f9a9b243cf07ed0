"""The track-and-grasp machine's configuration (``armsm.track``): ``TrackConfig``, each field
documented where it is declared, ``TrackConfig.from_preset`` (the seed's numbers,
``hal.dofbot.preset``) and ``sim_config`` (the variant for the wrist-camera simulator).

Units: mm, degrees, seconds, pixels; servo angles as the vendor writes them; the arm frame is
the DOFBOT's (+y front, z up). A configuration that cannot work raises
``armsm.config.ConfigError`` naming the field.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from armsm.config import ConfigError
from armsm.servo import JointMapping, PidGains
from hal.dofbot.preset import DOFBOT_PRO_TRACK, DofbotTrackPreset
from hal.simtrack import SIM_FOLLOW
from vision.detect import DetectorConfig
from vision.pipeline import VisionConfig
from vision.tracks import TrackerConfig


@dataclass
class TrackConfig:
    """Everything the track-and-grasp machine needs besides the arm; ``from_preset`` fills it
    with the seed's numbers (``hal.dofbot.preset``). Postures are six servo angles (deg)."""

    # -- centring ----------------------------------------------------------------------------
    #: the pixel (u, v) the servo centres the tag on
    image_centre_px: tuple[float, float] = (320.0, 240.0)
    #: the seed's centring tolerance (px; S: 2): the PID deadband's upper bound, and the
    #: counting rule's tolerance
    centre_tol_px: float = 2.0
    #: how far off the centre (px, each axis) a decision may still be taken: the grasp point
    #: is computed from pixel + depth + FK, not assumed at the centre (``armsm.track``)
    decide_tol_px: float = 40.0

    # -- stillness (``armsm.stillness``) -----------------------------------------------------
    #: the stillness fit's window (s)
    settle_s: float = 0.3
    #: bound on the tag's arm-frame speed across the view (mm/s)
    still_mm_s: float = 1.0
    #: bound on its speed along the view (mm/s): the depth comes in 1 mm steps, so a 0.3 s
    #: window can certify only a few mm/s there; a tag on the table cannot move without moving
    #: across the view too
    still_axial_mm_s: float = 6.0
    #: the bounds' width: speed + this many standard deviations
    still_sigmas: float = 3.0
    #: floor of the per-frame position noise across the view (mm)
    lateral_sigma_floor_mm: float = 0.05
    #: floor of the per-frame position noise along the view (mm)
    depth_sigma_floor_mm: float = 0.3
    #: located frames (with depth) needed in the window
    min_depth_frames: int = 8
    #: frames in ``validating`` that must confirm the decision before the grasp
    confirm_frames: int = 2

    # -- servo (``armsm.visualservo``) -------------------------------------------------------
    #: the servo law: "jacobian" (image Jacobian from FK, feed-forward) or the vendor "pid"
    servo: str = "jacobian"
    #: fraction of the centring move sent (the servos' own motion time smooths it)
    servo_gain: float = 1.0
    #: feed-forward: the tag's arm-frame velocity times this (s) leads the point centred
    servo_lead_s: float = 0.1
    #: the feed-forward velocity is a line through the newest this many located points
    lead_frames: int = 4
    #: at most this much change per command (deg, per servo move)
    max_step_deg: float = 6.0
    #: at most this far from the anchor, the posture where tracking began (deg)
    max_travel_deg: float = 60.0
    #: the depth assumed before any valid depth (mm)
    servo_depth_mm: float = 250.0
    #: the vendor PID on the u error (servo 1)
    pid_x: PidGains = field(default_factory=lambda: PidGains.per_frame(
        0.25, 0.1, 0.05, 30.0, deadband_px=1.0))
    #: the vendor PID on the v error (servos 2-4); its deadband is the Jacobian law's too
    pid_y: PidGains = field(default_factory=lambda: PidGains.per_frame(
        0.25, 0.1, 0.05, 30.0, deadband_px=1.0))
    #: PID outputs -> servo angles, and how servos 2-4 are coupled
    mapping: JointMapping = field(default_factory=JointMapping)
    #: servo changes smaller than this (deg, every servo) are not sent
    min_step_deg: float = 0.05
    #: the image Jacobian's FK is reused while every joint stays this close (deg) to where it
    #: was taken (0: taken every frame)
    jacobian_reuse_deg: float = 0.5

    # -- locating and grasping (``armsm.grasp``) ---------------------------------------------
    #: the wrist camera's intrinsics (fx, fy, cx, cy px; undistorted)
    camera: tuple[float, float, float, float] = (477.574, 477.557, 319.382, 238.641)
    #: hand-eye transform: rotation about x (deg) from the gripping-point frame to the camera
    hand_eye_rx_deg: float = -90.0
    #: hand-eye transform: translation (mm, gripping-point frame)
    hand_eye_t_mm: tuple[float, float, float] = (0.0, -90.0, 50.0)
    #: hand-eye transform: a full rotation (its 9 entries row by row; the columns are the
    #: optical frame's axes in the gripping-point frame), e.g. from ``armsm calibrate
    #: hand-eye`` (``armsm track --hand-eye``); when set it replaces ``hand_eye_rx_deg``
    hand_eye_rotation: tuple[float, float, float, float, float, float, float, float,
                             float] | None = None
    #: added to the arm-frame point (mm, DOFBOT frame; the seed's per-unit offsets)
    offset_mm: tuple[float, float, float] = (-11.0, -3.9, -41.4)
    #: z correction ``(hypot(x, y) - z_ref_radius_mm) * z_gain`` (mm): its reference radius
    z_ref_radius_mm: float = 181.0
    #: z correction: its gain (mm per mm of radius)
    z_gain: float = 0.2
    #: the grasp point lies this far below the tag's face (mm)
    grasp_below_top_mm: float = 0.0
    #: the distance gate: the grasp point's horizontal distance from the base must lie between
    #: these (mm, exclusive)
    distance_mm: tuple[float, float] = (180.0, 300.0)
    #: servo 4 is capped at this (deg) in the approach
    servo4_cap: float = 90.0
    #: servo 5 (the wrist, deg) with ``wrist="fixed"``
    servo5: float = 90.0
    #: "seed": servo 5 from the tag's corners (S; ``wrist_rule``); "fixed": ``servo5``
    wrist: str = "seed"
    #: the seed's wrist rule (``armsm.servo.wrist_from_corners`` keywords)
    wrist_rule: dict = field(default_factory=lambda: {
        "fold_deg": 45.0, "gain": 2.0, "wrap_above_deg": 135.0, "wrap_by_deg": 90.0})
    #: the buzzer sounds this long (s) on the decision
    buzzer_s: float = 1.0

    # -- postures and the gripper ------------------------------------------------------------
    #: the recognition posture (six servo angles, deg)
    follow: tuple[float, ...] = (90.0, 150.0, 12.0, 20.0, 90.0, 30.0)
    #: the place posture (six servo angles, deg; servo 6 is replaced by the grasp angle)
    place: tuple[float, ...] = (130.0, 55.0, 34.0, 16.0, 90.0, 125.0)
    #: the gripper (servo 6, deg) open, while looking and approaching
    gripper_open: float = 30.0
    #: the gripper (servo 6, deg) closed on a block; at or above this a gripper without
    #: angle control is told "close"
    gripper_grasp: float = 125.0
    #: the gripper (servo 6, deg) opened to release the block at the place posture
    gripper_release: float = 90.0
    #: servo 2 (deg) for the lift after the grasp
    lift_servo2: float = 120.0
    #: servo 2 (deg) for the retreat after the release
    after_release_servo2: float = 90.0

    # -- vision and timing -------------------------------------------------------------------
    #: the per-frame vision step (detector, tracker, depth)
    vision: VisionConfig = field(default_factory=lambda: VisionConfig(
        detector=DetectorConfig(quad_decimate=2.0, quad_sigma=0.0, refine_edges=True,
                                decode_sharpening=0.25),
        tracker=TrackerConfig(q_px2_s3=20.0)))
    #: no track this long (s) while tracking/settling/validating: back to searching
    tag_lost_s: float = 0.5
    #: no frame this long (s) while looking (searching to validating) is a fault
    camera_timeout_s: float = 1.0
    #: a motion may take its expected time plus this (s) before it is a fault
    motion_margin_s: float = 3.0
    #: after a refusal, no new decision for this long (s) ...
    retry_s: float = 2.0
    #: ... unless the tag moves this far (mm, arm frame)
    retry_move_mm: float = 15.0
    #: require the arm-frame stillness (off only for the benchmark's counting rule)
    require_stationary: bool = True
    #: the depth readings' resolution (mm): the stillness bounds along the view allow for
    #: errors of half a step in runs (0: none; ``armsm.stillness``)
    depth_step_mm: float = 1.0
    #: how long joint read-backs are kept (s) to interpolate the joints at a frame's exposure
    #: (0: the joints read back when the frame is handled; ``armsm.joints``)
    joint_history_s: float = 0.5
    #: per-state timeouts (s) by state name (a parent's covers its children)
    timeouts: dict[str, float] = field(default_factory=lambda: {"validating": 2.0})

    def __post_init__(self) -> None:
        if self.servo not in ("jacobian", "pid"):
            raise ConfigError(f"servo must be 'jacobian' or 'pid', got {self.servo!r}")
        if self.wrist not in ("seed", "fixed"):
            raise ConfigError(f"wrist must be 'seed' or 'fixed', got {self.wrist!r}")
        lo, hi = self.distance_mm
        if not 0 <= lo < hi:
            raise ConfigError(f"distance_mm must be (min, max) with 0 <= min < max, got "
                              f"{self.distance_mm!r}")
        if self.hand_eye_rotation is not None:
            r = np.array(self.hand_eye_rotation, dtype=float)
            r = r.reshape(3, 3) if r.size == 9 else r
            if r.shape != (3, 3) or not np.all(np.isfinite(r)) or \
                    np.abs(r.T @ r - np.eye(3)).max() > 1e-6 or np.linalg.det(r) < 0:
                raise ConfigError("hand_eye_rotation must be a rotation matrix's 9 entries, "
                                  "row by row (orthonormal, det +1)")
        for name in ("centre_tol_px", "decide_tol_px", "settle_s", "still_mm_s",
                     "still_axial_mm_s", "still_sigmas", "tag_lost_s", "camera_timeout_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)!r}")

    @classmethod
    def from_preset(cls, preset: DofbotTrackPreset = DOFBOT_PRO_TRACK, fps: float = 30.0,
                    **overrides: Any) -> TrackConfig:
        """The seed's numbers (``preset``) at ``fps``, then ``overrides`` (field names)."""
        t, g, c, d = preset.tracker, preset.grasp, preset.camera, preset.detector
        gains = PidGains.per_frame(t.kp, t.ki, t.kd, fps, deadband_px=min(1.0, t.centre_tol_px))
        w = preset.wrist_from_tag
        kw: dict[str, Any] = dict(
            image_centre_px=t.image_centre_px, centre_tol_px=t.centre_tol_px,
            pid_x=gains, pid_y=gains,
            mapping=JointMapping(out_scale=t.out_scale, servo3_div=t.servo3_div,
                                 servo4_div=t.servo4_div),
            camera=(c.fx, c.fy, c.cx, c.cy), hand_eye_rx_deg=preset.hand_eye.rx_deg,
            hand_eye_t_mm=preset.hand_eye.t_mm, offset_mm=g.offset_mm,
            z_ref_radius_mm=g.z_ref_radius_mm, z_gain=g.z_gain, distance_mm=g.distance_mm,
            servo4_cap=g.servo4_cap, servo5=g.servo5,
            wrist_rule={"fold_deg": w.seed_fold_deg, "gain": w.gain,
                        "wrap_above_deg": w.wrap_above_deg, "wrap_by_deg": w.wrap_by_deg},
            buzzer_s=g.buzzer_s, follow=preset.follow, place=preset.place,
            gripper_open=preset.gripper_open, gripper_grasp=preset.gripper_grasp,
            gripper_release=preset.gripper_release, lift_servo2=g.lift_servo2,
            after_release_servo2=g.after_release_servo2,
            vision=VisionConfig(
                detector=DetectorConfig(family=d.family, quad_decimate=d.quad_decimate,
                                        quad_sigma=d.quad_sigma,
                                        refine_edges=bool(d.refine_edges),
                                        decode_sharpening=d.decode_sharpening),
                tracker=TrackerConfig(q_px2_s3=20.0)),
        )
        kw.update(overrides)
        return cls(**kw)

    def hand_eye(self) -> np.ndarray:
        """The hand-eye transform (4 x 4, mm): the optical frame in the gripping-point frame,
        rotation ``hand_eye_rotation`` (or Rx(``hand_eye_rx_deg``)), translation
        ``hand_eye_t_mm``."""
        from hal.dofbot.kinematics import hand_eye_matrix

        m = hand_eye_matrix(self.hand_eye_rx_deg, self.hand_eye_t_mm)
        if self.hand_eye_rotation is not None:
            m[:3, :3] = np.array(self.hand_eye_rotation, dtype=float).reshape(3, 3)
        return m

    def with_hand_eye(self, matrix: np.ndarray) -> TrackConfig:
        """This configuration with the hand-eye transform ``matrix`` (4 x 4, mm; e.g.
        ``calib.handeye.load_hand_eye``) in place of its hand-eye numbers."""
        import dataclasses

        m = np.asarray(matrix, dtype=float)
        return dataclasses.replace(
            self, hand_eye_rotation=tuple(float(v) for v in m[:3, :3].ravel()),
            hand_eye_t_mm=tuple(float(v) for v in m[:3, 3]))

    def intrinsics(self) -> np.ndarray:
        """The camera matrix K (3 x 3, px) of ``camera``."""
        fx, fy, cx, cy = self.camera
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def sim_config(**overrides: Any) -> TrackConfig:
    """The seed's configuration for the simulator (``hal.simtrack``): no per-unit offsets or
    empirical z correction (the simulated servos are exact), the grasp 20 mm below the tag's
    face (the middle of a 40 mm block), and a recognition posture that looks down at the table
    (``SIM_FOLLOW``; the seed's follow posture looks ahead, at a block held in the hand)."""
    kw: dict[str, Any] = dict(offset_mm=(0.0, 0.0, 0.0), z_gain=0.0, grasp_below_top_mm=20.0,
                              follow=SIM_FOLLOW)
    kw.update(overrides)
    return TrackConfig.from_preset(**kw)


__all__ = ["SIM_FOLLOW", "TrackConfig", "sim_config"]
