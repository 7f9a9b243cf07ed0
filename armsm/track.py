"""Track and grasp (seed 000): a DOFBOT Pro with a depth camera on its wrist follows an AprilTag
until the tag's centre sits at the image centre; once the tag has been still (in the arm frame,
not just in the image), its depth is valid and it is within reach, the buzzer sounds and the arm
grasps it, places it, and returns to the recognition posture.

    idle ─start─▶ returning ─ready─▶ searching ─found─▶ tracking ─centred─▶ settling ─still─▶
                     ▲  └─rest─▶ idle     ▲  ◀──lost── (tracking, settling, validating)   │
                     │                    │          tracking ◀─moved─ settling/validating │
                     │                    │          tracking ◀─refuse─ validating ◀───────┘
                     │                                                   │ grasp (buzzer)
                     └─placed─ placing {carry ─release─▶ release ─retreat─▶ retreat} ◀─carry─┐
                                          grasping {orient ─approach─▶ approach ─grip─▶ close
                                                    ─lift─▶ lift} ─────────────────────────────┘
    fault (any state): halt, clear alarms, ``recover`` to returning (then idle); a fault while
    returning, or an arm that stops answering: stopped.

Every frame while searching/tracking/settling/validating goes through ``VisionStep`` (detect,
Kalman-track, depth under the track); the lowest-id confirmed track is followed (and kept while
it lives). When the tag is detected in a frame it is *located in the arm frame*: the raw
detection centre + the depth under the track -> camera point (intrinsics) -> arm frame with FK
of the joints the arm **had** when the frame was exposed and the hand-eye transform. The joints
are read back (``arm.joints()``; the commanded ones lag the arm by the servos' motion time) once
a frame and logged with their clock time for ``joint_history_s``; a frame arrives after its
exposure (its ``timestamp``, on the machine's clock) while the arm moves on, so the joints for
it are interpolated between the read-backs around its timestamp (a timestamp outside the log:
the newest read-back).

Visual servo (``servo="jacobian"``, default): the located point, led by its arm-frame velocity
over the newest ``lead_frames`` points times ``servo_lead_s`` (feed-forward), is projected at
the newest read-back joints; the pixel error through the inverse numerical image Jacobian
(servo 1 and servos 2-4 coupled as the vendor couples them; its FK is reused while the joints
stay within ``jacobian_reuse_deg`` of where it was taken) gives the servo change that centres
it, clamped to ``max_step_deg`` per command and ``max_travel_deg`` from the posture where
tracking began, added to the read-back joints. Error within the PID deadband: nothing is
sent. ``servo="pid"`` is the vendor's two PIDs on the track's centre error (``armsm.servo``),
kept for comparison.

The grasp decision is not a frame count and does not wait for the servo. The located points of
the last ``settle_s`` (one track) are fitted with a line against time (``armsm.stillness``): the
tag's arm-frame velocity, split into across the view (from the pixels, precise) and along it
(from the depth, coarse), each with an upper confidence bound (speed + ``still_sigmas`` std, the
std from the fit residuals, floored by ``lateral_sigma_floor_mm``/``depth_sigma_floor_mm``), and
a change test on the newest frames (a creep that began a few frames ago). ``still``: both bounds
under ``still_mm_s``/``still_axial_mm_s`` and the change test passed. A tag the arm follows
perfectly is still in the image; only this arm-frame estimate sees it move, and the camera's own
motion is in it through FK, so the arm need not have settled. The fit keeps running sums of
the window (plain floats), updated as frames come and go.

The fit, its bounds and the depth-step allowance are in ``armsm.stillness``.

``centred`` (tracking -> settling): the track within ``decide_tol_px`` of the image centre. The
grasp point comes from pixel + depth + FK, not from the tag being at the centre (the seed centred
to 2 px because it had no such computation), so the tolerance is only what the geometry needs:
the whole block (40 mm: 60-110 px at 180-300 mm, more closer) stays well inside the 640 x 480
frame, so corners, wrist angle and the depth window under the centre are whole, and the point
stays near the optical axis where the undistorted intrinsics used by ``locate`` are accurate.
``still`` (settling -> validating) as above. ``validating`` (next frame) re-checks the
tolerance and stillness, then depth (valid), the distance gate (``distance_mm``, exclusive;
else "too far or too close"), the wrist angle from the corners, and IK; the grasp target is the
fitted arm-frame point at this frame (its depth averaged over the window). No depth for
``settle_s``: ``still`` too, and validating refuses it. Any refusal goes back to tracking with
its reason and holds off for ``retry_s`` unless the tag moves by ``retry_move_mm``. Tag lost in
tracking/settling/validating: searching (during grasping/placing the motion goes on). Units:
mm, degrees, seconds, pixels; the arm frame is the DOFBOT's (+y front).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from armsm.core import EventLog, MachineBase
from armsm.servo import (
    JointMapping,
    Pid,
    PidGains,
    centring_step,
    coupled_shift,
    pixel_error,
    wrist_from_corners,
)
from armsm.stillness import RECENT, ArmMotion, Window, fit_window, line_fit
from hal.arm import Arm, Motion
from hal.clock import Clock
from hal.dofbot.kinematics import DofbotKinematics, camera_pose, hand_eye_matrix, hand_eye_pair
from hal.dofbot.preset import DOFBOT_PRO_TRACK, DofbotTrackPreset
from hal.errors import UnreachableError
from vision.detect import DetectorConfig
from vision.pipeline import VisionConfig, VisionStep
from vision.tracks import TrackerConfig


@dataclass
class TrackConfig:
    """Everything the track-and-grasp machine needs besides the arm; ``from_preset`` fills it
    with the seed's numbers (``hal.dofbot.preset``).

    Centring: ``image_centre_px`` target (u, v); ``centre_tol_px`` (S: 2; the PID deadband's
    upper bound, and the counting rule's tolerance); ``decide_tol_px``: how far off centre a
    decision may still be taken (see the module doc). Stillness: ``settle_s`` (the fit window,
    s), ``min_depth_frames`` (located frames needed in it), ``still_mm_s`` (bound on the speed
    across the view, mm/s), ``still_axial_mm_s`` (along it: the depth comes in 1 mm steps, so a
    0.3 s window can certify only a few mm/s there; a tag on the table cannot move without
    moving across the view too), ``still_sigmas`` (the bounds' width), floors of the
    per-frame position noise ``lateral_sigma_floor_mm``/``depth_sigma_floor_mm``. Servo:
    ``servo`` ("jacobian" or the vendor "pid"), ``servo_gain`` (fraction of the centring move
    sent; the servos' own motion time smooths it), ``servo_lead_s``/``lead_frames``
    (feed-forward), ``max_step_deg`` (per command), ``max_travel_deg`` (from the anchor),
    ``servo_depth_mm`` (assumed before any depth), ``pid_x``, ``pid_y``, ``mapping``,
    ``min_step_deg`` (smaller changes are not sent). Grasp: intrinsics
    ``camera`` (fx, fy, cx, cy px), hand-eye ``hand_eye_rx_deg``/``hand_eye_t_mm``,
    ``offset_mm`` added to the arm-frame point, z correction ``(hypot(x, y) - z_ref_radius_mm) *
    z_gain``, ``grasp_below_top_mm`` (the grasp point below the tag's face), ``distance_mm``
    gate, ``servo4_cap``, ``wrist`` ("seed": servo 5 from the corners, S; "fixed": ``servo5``).
    Postures are six servo angles. ``tag_lost_s``: no track this long -> searching;
    ``camera_timeout_s``: no frame this long while looking -> fault; ``motion_margin_s``: a
    motion may take its expected time plus this; ``require_stationary``: require the arm-frame
    stillness (off only for the benchmark's counting rule). ``jacobian_reuse_deg``: the image
    Jacobian's FK is reused while every joint stays this close to where it was taken (0: taken
    every frame). ``depth_step_mm``: the depth readings' resolution; the stillness bounds
    along the view allow for errors of half a step in runs (0: none; see the module doc).
    ``joint_history_s``: how long joint read-backs are kept to interpolate the joints at a
    frame's exposure (0: the joints read back when the frame is handled)."""

    image_centre_px: tuple[float, float] = (320.0, 240.0)
    centre_tol_px: float = 2.0
    decide_tol_px: float = 40.0
    settle_s: float = 0.3
    still_mm_s: float = 1.0
    still_axial_mm_s: float = 6.0
    still_sigmas: float = 3.0
    lateral_sigma_floor_mm: float = 0.05
    depth_sigma_floor_mm: float = 0.3
    min_depth_frames: int = 8
    confirm_frames: int = 2
    servo: str = "jacobian"
    servo_gain: float = 1.0
    servo_lead_s: float = 0.1
    lead_frames: int = 4
    max_step_deg: float = 6.0
    max_travel_deg: float = 60.0
    servo_depth_mm: float = 250.0
    pid_x: PidGains = field(default_factory=lambda: PidGains.per_frame(
        0.25, 0.1, 0.05, 30.0, deadband_px=1.0))
    pid_y: PidGains = field(default_factory=lambda: PidGains.per_frame(
        0.25, 0.1, 0.05, 30.0, deadband_px=1.0))
    mapping: JointMapping = field(default_factory=JointMapping)
    min_step_deg: float = 0.05
    camera: tuple[float, float, float, float] = (477.574, 477.557, 319.382, 238.641)
    hand_eye_rx_deg: float = -90.0
    hand_eye_t_mm: tuple[float, float, float] = (0.0, -90.0, 50.0)
    offset_mm: tuple[float, float, float] = (-11.0, -3.9, -41.4)
    z_ref_radius_mm: float = 181.0
    z_gain: float = 0.2
    grasp_below_top_mm: float = 0.0
    distance_mm: tuple[float, float] = (180.0, 300.0)
    servo4_cap: float = 90.0
    servo5: float = 90.0
    wrist: str = "seed"
    wrist_rule: dict = field(default_factory=lambda: {
        "fold_deg": 45.0, "gain": 2.0, "wrap_above_deg": 135.0, "wrap_by_deg": 90.0})
    buzzer_s: float = 1.0
    follow: tuple[float, ...] = (90.0, 150.0, 12.0, 20.0, 90.0, 30.0)
    place: tuple[float, ...] = (130.0, 55.0, 34.0, 16.0, 90.0, 125.0)
    gripper_open: float = 30.0
    gripper_grasp: float = 125.0
    gripper_release: float = 90.0
    lift_servo2: float = 120.0
    after_release_servo2: float = 90.0
    vision: VisionConfig = field(default_factory=lambda: VisionConfig(
        detector=DetectorConfig(quad_decimate=2.0, quad_sigma=0.0, refine_edges=True,
                                decode_sharpening=0.25),
        tracker=TrackerConfig(q_px2_s3=20.0)))
    tag_lost_s: float = 0.5
    camera_timeout_s: float = 1.0
    motion_margin_s: float = 3.0
    retry_s: float = 2.0
    retry_move_mm: float = 15.0
    require_stationary: bool = True
    jacobian_reuse_deg: float = 0.5
    depth_step_mm: float = 1.0
    joint_history_s: float = 0.5
    timeouts: dict[str, float] = field(default_factory=lambda: {"validating": 2.0})

    def __post_init__(self) -> None:
        if self.servo not in ("jacobian", "pid"):
            raise ValueError(f"servo must be 'jacobian' or 'pid', got {self.servo!r}")
        if self.wrist not in ("seed", "fixed"):
            raise ValueError(f"wrist must be 'seed' or 'fixed', got {self.wrist!r}")
        lo, hi = self.distance_mm
        if not 0 <= lo < hi:
            raise ValueError(f"distance_mm must be (min, max) with 0 <= min < max, got "
                             f"{self.distance_mm!r}")
        for name in ("centre_tol_px", "decide_tol_px", "settle_s", "still_mm_s",
                     "still_axial_mm_s", "still_sigmas", "tag_lost_s", "camera_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")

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

    def intrinsics(self) -> np.ndarray:
        fx, fy, cx, cy = self.camera
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class GraspTarget:
    """A located tag: pixel (u, v), depth (mm), camera point and arm-frame point (mm), the
    grasp point after offsets and corrections (mm, DOFBOT frame), its horizontal distance."""

    pixel: tuple[float, float]
    depth_mm: float
    camera_mm: tuple[float, float, float]
    arm_mm: tuple[float, float, float]
    target_mm: tuple[float, float, float]
    distance_mm: float

    def as_dict(self) -> dict:
        return {"pixel": [round(v, 3) for v in self.pixel], "depth_mm": round(self.depth_mm, 2),
                "camera_mm": [round(v, 2) for v in self.camera_mm],
                "arm_mm": [round(v, 2) for v in self.arm_mm],
                "target_mm": [round(v, 2) for v in self.target_mm],
                "distance_mm": round(self.distance_mm, 2)}


def locate(config: TrackConfig, kin: DofbotKinematics, joints, pixel, depth_mm: float,
           camera: np.ndarray | None = None) -> GraspTarget:
    """Pixel + depth (mm along the optical axis) -> camera point (intrinsics) -> arm frame (FK
    of ``joints`` and the hand-eye transform; or the 4x4 ``camera`` pose when given) -> grasp
    point (offsets, z correction)."""
    cam = camera if camera is not None else kin.camera_matrix(
        joints, hand_eye_matrix(config.hand_eye_rx_deg, config.hand_eye_t_mm))
    return _locate_at(config, hand_eye_pair(cam), pixel, depth_mm)


def _locate_at(config: TrackConfig, pose, pixel, depth_mm: float) -> GraspTarget:
    """``locate`` with the camera pose as a (rotation, origin mm) pair of plain floats."""
    fx, fy, cx, cy = config.camera
    u, v = float(pixel[0]), float(pixel[1])
    z = float(depth_mm)
    pc = ((u - cx) / fx * z, (v - cy) / fy * z, z)
    (r0, r1, r2), o = pose
    pa = (r0[0] * pc[0] + r0[1] * pc[1] + r0[2] * pc[2] + o[0],
          r1[0] * pc[0] + r1[1] * pc[1] + r1[2] * pc[2] + o[1],
          r2[0] * pc[0] + r2[1] * pc[1] + r2[2] * pc[2] + o[2])
    off = config.offset_mm
    x, y, zz = pa[0] + off[0], pa[1] + off[1], pa[2] + off[2]  # as grasp_at, all floats here
    dist = math.hypot(x, y)
    zz = zz + (dist - config.z_ref_radius_mm) * config.z_gain - config.grasp_below_top_mm
    return GraspTarget((u, v), z, pc, pa, (x, y, zz), dist)


def grasp_at(config: TrackConfig, pixel, depth_mm: float, camera_mm, arm_mm) -> GraspTarget:
    """The grasp target for the arm-frame point ``arm_mm`` (offsets, z correction)."""
    pa = (float(arm_mm[0]), float(arm_mm[1]), float(arm_mm[2]))
    off = config.offset_mm
    x, y, zz = pa[0] + float(off[0]), pa[1] + float(off[1]), pa[2] + float(off[2])
    dist = math.hypot(x, y)
    zz = zz + (dist - config.z_ref_radius_mm) * config.z_gain - config.grasp_below_top_mm
    return GraspTarget((float(pixel[0]), float(pixel[1])), float(depth_mm),
                       tuple(float(c) for c in camera_mm[:3]), pa, (x, y, zz), dist)


class TrackAndGrasp(MachineBase):
    """The track-and-grasp machine; see the module docstring. Embed it as::

        m = TrackAndGrasp(arm, TrackConfig.from_preset(), clock=clock)
        m.go()
        for frame in camera:   # hal.camera.CameraFrame with depth, or None
            m.step(frame)
    """

    INITIAL: ClassVar[str] = "idle"
    RECOVERY_STATE: ClassVar[str] = "returning"
    STATES: ClassVar[list] = [
        "idle", "returning", "searching", "tracking", "settling", "validating",
        {"name": "grasping", "children": ["orient", "approach", "close", "lift"],
         "initial": "orient"},
        {"name": "placing", "children": ["carry", "release", "retreat"], "initial": "carry"},
        "fault", "stopped",
    ]
    _LOOKING = ["tracking", "settling", "validating"]
    TRANSITIONS: ClassVar[list] = [
        ["start", "idle", "returning"],
        ["ready", "returning", "searching"],
        ["rest", "returning", "idle"],
        ["found", "searching", "tracking"],
        ["lost", _LOOKING, "searching"],
        ["centred", "tracking", "settling"],
        ["moved", ["settling", "validating"], "tracking"],
        ["still", "settling", "validating"],
        ["refuse", "validating", "tracking"],
        ["grasp", "validating", "grasping_orient"],
        ["approach", "grasping_orient", "grasping_approach"],
        ["grip", "grasping_approach", "grasping_close"],
        ["lift", "grasping_close", "grasping_lift"],
        ["carry", "grasping_lift", "placing_carry"],
        ["release", "placing_carry", "placing_release"],
        ["retreat", "placing_release", "placing_retreat"],
        ["placed", "placing_retreat", "returning"],
        ["recover", "fault", "returning"],
    ]
    #: the trigger that follows each motion state once its motion is done
    _NEXT: ClassVar[dict] = {
        "grasping_orient": "approach", "grasping_approach": "grip", "grasping_close": "lift",
        "grasping_lift": "carry", "placing_carry": "release", "placing_release": "retreat",
        "placing_retreat": "placed",
    }

    def __init__(self, arm: Arm, config: TrackConfig | None = None, *,
                 clock: Clock | None = None, log: EventLog | None = None,
                 kinematics: DofbotKinematics | None = None, vision: Any = None) -> None:
        self.config = config or TrackConfig.from_preset()
        super().__init__(clock or arm.clock, log, self.config.timeouts)
        self.arm = arm
        self.kin = kinematics or arm.kin or DofbotKinematics()
        self.vision = vision or VisionStep(self.config.vision)
        self.pid_x = Pid(self.config.pid_x)
        self.pid_y = Pid(self.config.pid_y)
        self.motion: Motion | None = None
        self.deadline = 0.0
        self.command: tuple[float, ...] = tuple(self.config.follow)
        self.anchor: tuple[float, ...] = tuple(self.config.follow)
        self.target_id: Any = None
        self.track: Any = None
        self.result: Any = None
        self.error_px: tuple[float, float] | None = None
        self.target: GraspTarget | None = None
        self.grasp_servos: tuple[float, ...] = ()
        self.wrist = self.config.servo5
        self.fault_reason = ""
        self.grasps = 0
        self.placed = 0
        self.refusals: list[dict] = []
        self._resume = True
        self._cycle_open = False  # a tag was grasped since the last return
        self._last_frame_t = self.now
        self._last_vision_t: float | None = None
        self._seen_t = self.now
        self._corners: dict[Any, tuple] = {}
        self._window = Window()                          # (t, arm-frame point mm)
        self._lead: tuple[float, float, float] | None = None
        self._refused: tuple[float, tuple[float, float, float] | None] | None = None
        self._servo_t: float | None = None
        self._hand_eye = hand_eye_matrix(self.config.hand_eye_rx_deg, self.config.hand_eye_t_mm)
        self._q: tuple[float, ...] | None = None        # joints read back at this frame
        self._he_pair = hand_eye_pair(self._hand_eye)
        self._pose: tuple | None = None                  # camera (rotation, origin mm) now
        self._pose_f: tuple | None = None                # camera pose at the frame's time
        self._joint_log: list[tuple[float, tuple[float, ...]]] = []  # (t, joints read back)
        self._pixel: tuple[float, float] | None = None   # raw detection centre this frame
        self._point: GraspTarget | None = None           # the tag located this frame
        self._serial: Any = None
        self._motion: ArmMotion | None = None
        self._last_depth = self.config.servo_depth_mm
        self._depth_t = -math.inf
        self._gated: tuple[float, float] | None = None
        self._confirmed = 0
        self._jac_poses: tuple | None = None             # (joints, camera poses) reused
        self._bounds: tuple | None = None                # (anchor, limits, travel, bounds)

    # -- public control ----------------------------------------------------------------------
    @property
    def tag_motion(self) -> ArmMotion | None:
        """The tag's arm-frame motion over the stillness window at the latest frame (what the
        grasp decision reads), or None while there is too little of it."""
        return self._motion

    def go(self) -> None:
        """Start: move to the recognition posture, then search for a tag."""
        self.now = self.clock.now()
        self._resume = True
        self.fire("start", "go")
        self._run_entries()

    # -- looking: vision every frame ---------------------------------------------------------
    def _see(self) -> bool:
        """Run vision on this frame; False when there was none (camera timeout -> fault).
        Sets ``self.track`` (the followed tag's track or None) and, when the tag was detected in
        this frame, locates it in the arm frame (``_observe``)."""
        f = self.frame
        if f is None:
            if self.now - self._last_frame_t > self.config.camera_timeout_s:
                self.fire("fault", f"camera stopped: no frame for "
                                   f"{self.now - self._last_frame_t:.1f} s while {self.state}")
            return False
        self._last_frame_t = self.now
        t = float(f.timestamp)
        if self._last_vision_t is not None and not t > self._last_vision_t:
            return False  # a repeated or out-of-order frame: nothing new
        self._last_vision_t = t
        self.result = res = self.vision.step(f.image, t, getattr(f, "depth", None))
        self._pixel = None
        for d in res.detections:
            self._corners[d.id] = (d.corners, d.center)
        tracks = {tr.tag_id: tr for tr in res.tracks}
        if self.target_id not in tracks:
            self.target_id = min(tracks) if tracks else None
        self.track = tracks.get(self.target_id)
        det = next((d for d in res.detections if d.id == self.target_id), None)
        self._gated = None
        if self.track is not None and self.track.missed > 0:
            # coasting on its prediction: not seen in this frame. A detection the tracker gated
            # out (its model has the camera still; the arm's own moves break that) still steers
            # the servo, but nothing is judged from it
            if det is not None:
                self._gated = tuple(det.center)
            self.track = None
        if self.track is not None:
            self._seen_t = self.now
            self._pixel = tuple(det.center) if det is not None else tuple(self.track.center)
            # the error is the detection's: the track's filtered centre lags the image motion
            # that the arm itself causes
            self.error_px = pixel_error(self._pixel, self.config.image_centre_px)
            self._observe(t)
        elif self._gated is not None and self.state in self._LOOKING:
            self._pixel = self._gated
            self.error_px = pixel_error(self._pixel, self.config.image_centre_px)
            self._read_joints(t)
            self._point, self._motion = None, None
            self._servo()
        return True

    def _read_joints(self, t: float) -> None:
        """Read the joints back (``_q``, camera pose ``_pose``: where the arm is now, what the
        servo starts from) and log them; ``_pose_f``: the camera pose at the frame's exposure
        time ``t``, from the joints interpolated between the logged read-backs around it (a
        frame arrives after it was exposed, and the arm moves on meanwhile). A frame older than
        the log or not older than this read-back (no latency, or a camera on another clock)
        uses this read-back."""
        q = tuple(map(float, self.arm.joints()))
        now = self.clock.now()
        self._q, self._pose = q, self._camera_pose(q)
        self._pose_f = self._pose
        keep = self.config.joint_history_s
        if keep <= 0:
            return
        log = self._joint_log
        if log and not now > log[-1][0]:
            log.pop()  # read again at the same instant: keep the newer read-back
        log.append((now, q))
        while log[0][0] < now - keep:
            log.pop(0)
        if not log[0][0] <= t < now:
            return
        i = len(log) - 2
        while log[i][0] > t:
            i -= 1
        (t0, q0), (t1, q1) = log[i], log[i + 1]
        f = (t - t0) / (t1 - t0)
        self._pose_f = self._camera_pose(tuple([a + (b - a) * f for a, b in zip(q0, q1)]))

    def _observe(self, t: float) -> None:
        """Locate the tag in the arm frame at this frame: the raw detection centre, the depth
        under the track and FK of the joints the arm *has* now (read back, not commanded: the
        servos lag their commands), and add it to the stillness window (the last ``settle_s``;
        a new track serial starts a new window)."""
        tr = self.track
        self._read_joints(t)
        pose = self._pose_f
        w = self._window
        if tr.serial != self._serial:
            self._serial = tr.serial
            self._window = w = Window()
        self._point = None
        if tr.depth is not None and tr.depth.valid:
            self._last_depth = float(tr.depth.mm)
            self._depth_t = t
            self._point = _locate_at(self.config, pose, self._pixel, tr.depth.mm)
            w.add(t, self._point.arm_mm)
        w.drop_before(t - self.config.settle_s - 1e-6)
        self._motion, self._lead = None, None
        if self._point is not None:
            r = pose[0]
            late = self._tails(w)
            self._motion = fit_window(self.config, w, (r[0][2], r[1][2], r[2][2]), late)

    def _tails(self, w: Window) -> tuple | None:
        """The sums of the window's newest entries: sets ``_lead`` (the feed-forward velocity:
        a line through the newest ``lead_frames``, see ``_lead_velocity``) and returns those of
        the change test's newest ``RECENT`` (None: too few for the test)."""
        n, k = len(w), self.config.lead_frames
        self._lead = None
        if n >= max(3, k):
            _, den, _, vel, _ = line_fit(w.tail(k))
            self._lead = vel if den > 0 else None
        return w.tail(RECENT) if n >= RECENT + 4 else None

    def _camera_pose(self, q) -> tuple:
        """The camera's optical frame at servo angles ``q`` as (rotation, origin mm), plain
        floats: the closed-form FK (``hal.dofbot.kinematics.camera_pose``) for the DOFBOT
        model, else the kinematics' own ``camera_matrix``."""
        if type(self.kin).camera_matrix is DofbotKinematics.camera_matrix:
            return camera_pose(q, self._he_pair)
        return hand_eye_pair(self.kin.camera_matrix(q, self._hand_eye))

    def _lost(self) -> bool:
        """True (and ``lost`` fired) when the tag has not been seen for ``tag_lost_s`` (a track
        coasting on its prediction does not count as seen; nothing is judged from it)."""
        if self.track is not None:
            return False
        gone = self.now - self._seen_t
        if gone > self.config.tag_lost_s:
            self.fire("lost", f"tag lost: not seen for {gone:.2f} s while {self.state}",
                      tag=self.target_id)
            return True
        return False

    def _centred(self) -> bool:
        """Within ``decide_tol_px`` of the image centre: close enough to decide (the grasp
        point is computed from pixel + depth + FK, not assumed at the centre)."""
        ex, ey = self.error_px
        tol = self.config.decide_tol_px
        return abs(ex) <= tol and abs(ey) <= tol

    def _servo(self) -> None:
        """One servo step on this frame (``config.servo``: "jacobian" or the vendor "pid")."""
        t = self._last_vision_t
        dt = 1.0 / 30.0 if self._servo_t is None else max(1e-3, t - self._servo_t)
        self._servo_t = t
        if self.config.servo == "pid" or self._q is None:
            ex, ey = self.error_px
            ox = self.pid_x.update(ex, dt)
            oy = self.pid_y.update(ey, dt)
            joints = self.config.mapping.joints(self.anchor, ox, oy)
        else:
            joints = self._jacobian_target()
            if joints is None:
                return
        tol = self.config.min_step_deg
        for a, b in zip(joints, self.command):
            if abs(a - b) >= tol:
                self.arm.move_joints(joints)
                self.command = joints
                return

    def _jacobian_target(self) -> tuple[float, ...] | None:
        """Joints that centre the tag: its arm-frame point (this frame's, or at the last depth
        when there is none), led by the fitted arm-frame velocity times ``servo_lead_s``
        (feed-forward: the servos take ~0.1 s to get where they are sent), projected at the
        joints the arm has now; the pixel error through the inverse image Jacobian gives the
        change (rate-limited to ``max_step_deg``), added to the read-back joints; kept within
        ``max_travel_deg`` of the anchor and the servo limits. None: nothing to send (error
        within the PID deadband, or a singular Jacobian)."""
        cfg = self.config
        q, pose = self._q, self._pose
        p = self._point.arm_mm if self._point is not None else \
            _locate_at(cfg, self._pose_f, self._pixel, self._last_depth).arm_mm
        v = self._lead_velocity()
        if v is not None and cfg.servo_lead_s > 0:
            lead = cfg.servo_lead_s
            p = (p[0] + v[0] * lead, p[1] + v[1] * lead, p[2] + v[2] * lead)
        uv = self._project(p, pose)
        err = (uv[0] - cfg.image_centre_px[0], uv[1] - cfg.image_centre_px[1])
        db = cfg.pid_x.deadband_px
        if abs(err[0]) <= db and abs(err[1]) <= db:
            return None
        jac = self._image_jacobian(p, q, uv)
        step = centring_step(err, jac, gain=cfg.servo_gain, max_step_deg=cfg.max_step_deg)
        if step is None:
            return None
        da, ds = step
        m = cfg.mapping
        inc = (da, ds, ds / m.servo3_div, ds / m.servo4_div)
        out = list(self.command)
        for i, (lo, hi) in enumerate(self._travel_bounds()):
            v = q[i] + inc[i]
            v = lo if v < lo else v
            out[i] = hi if v > hi else v  # min(hi, max(lo, v))
        return tuple(out)

    def _travel_bounds(self) -> tuple[tuple[float, float], ...]:
        """(min, max) deg of servos 1-4: their limits, and ``max_travel_deg`` from the
        anchor (kept while the anchor, the limits and the travel stay as they are)."""
        limits = getattr(self.kin, "limits", None)
        a, d, b = self.anchor, self.config.max_travel_deg, self._bounds
        if b is None or b[0] is not a or b[1] is not limits or b[2] != d:
            ranges = limits.ranges() if limits is not None else ((0, 180),) * 4
            b = self._bounds = (a, limits, d, tuple(
                (max(ranges[i][0], a[i] - d), min(ranges[i][1], a[i] + d)) for i in range(4)))
        return b[3]

    def _image_jacobian(self, p, q, uv) -> list[list[float]]:
        """d(u, v)/d(a, s) (px/deg) of the arm-frame point ``p`` at the joints ``q`` (``uv``:
        its pixel there): forward differences over ``JACOBIAN_H_DEG`` along the servo moves
        the servo law makes (``armsm.servo.image_jacobian``'s), from the camera poses at ``q``
        and at the two shifted joint sets. Those poses (the FK, most of this step's cost) are
        kept and reused while every joint stays within ``jacobian_reuse_deg`` of where they
        were taken, with ``p`` projected afresh: the Jacobian of the same point at joints that
        close differs by about as much as the forward difference's own error (~1 %)."""
        cache = self._jac_poses
        fresh = cache is None or len(cache[0]) != len(q)
        if not fresh:
            tol = self.config.jacobian_reuse_deg
            for a, b in zip(q, cache[0]):
                if abs(a - b) > tol:
                    fresh = True
                    break
        if fresh:
            h, m = JACOBIAN_H_DEG, self.config.mapping
            cache = self._jac_poses = (
                q, self._pose, self._camera_pose(coupled_shift(q, m, h, 0.0)),
                self._camera_pose(coupled_shift(q, m, 0.0, h)))
            base = uv
        else:
            base = self._project(p, cache[1])
        ua, us = self._project(p, cache[2]), self._project(p, cache[3])
        h = JACOBIAN_H_DEG
        return [[(ua[0] - base[0]) / h, (us[0] - base[0]) / h],
                [(ua[1] - base[1]) / h, (us[1] - base[1]) / h]]

    def _lead_velocity(self) -> tuple[float, float, float] | None:
        """Arm-frame velocity (mm/s) for the feed-forward: a line through the newest
        ``lead_frames`` located points (short, so that it lets go within ~0.1 s of a stop and
        the arm does not overshoot; the noise it lets through is ~0.2 mm/s here)."""
        return self._lead if self._point is not None else None

    def _project(self, p, pose) -> tuple[float, float]:
        """Pixel of the arm-frame point ``p`` (mm) for the camera ``pose`` (rotation, origin)."""
        fx, fy, cx, cy = self.config.camera
        r, o = pose
        d0, d1, d2 = p[0] - o[0], p[1] - o[1], p[2] - o[2]
        x = r[0][0] * d0 + r[1][0] * d1 + r[2][0] * d2
        y = r[0][1] * d0 + r[1][1] * d1 + r[2][1] * d2
        z = r[0][2] * d0 + r[1][2] * d1 + r[2][2] * d2
        return fx * x / z + cx, fy * y / z + cy

    def _reset_servo(self) -> None:
        self.pid_x.reset()
        self.pid_y.reset()
        self._servo_t = None
        self.anchor = tuple(self.command)

    def enter_searching(self) -> None:
        self.vision.reset()
        self._last_vision_t = None
        self.target_id, self.track = None, None
        self._last_frame_t = self.now
        self._window, self._motion, self._serial = Window(), None, None

    def step_searching(self) -> None:
        if self._see() and self.track is not None:
            self.fire("found", f"tag {self.track.tag_id} tracked", tag=self.track.tag_id,
                      center=self.track.center)

    def enter_tracking(self) -> None:
        self._reset_servo()

    def step_tracking(self) -> None:
        if not self._see() or self._lost() or self.track is None:
            return
        self._servo()
        if self._centred() and not self._holding_off():
            self.fire("centred", f"error ({self.error_px[0]:.1f}, {self.error_px[1]:.1f}) px, "
                                 f"within {self.config.decide_tol_px:g} px", tag=self.target_id)
            self._check_still()  # the window is already full when the tag was still before

    def _holding_off(self) -> bool:
        """After a refusal: wait ``retry_s``, or for the tag to move ``retry_move_mm``."""
        if self._refused is None:
            return False
        t, where = self._refused
        if self.now - t >= self.config.retry_s:
            self._refused = None
            return False
        here = self._point
        if where is not None and here is not None and \
                math.dist(here.arm_mm, where) >= self.config.retry_move_mm:
            self._refused = None
            return False
        return True

    def step_settling(self) -> None:
        if not self._see() or self._lost() or self.track is None:
            return
        self._servo()
        if not self._centred():
            self.fire("moved", self._moved_reason(), tag=self.target_id)
            return
        self._check_still()

    def _still(self) -> bool:
        return not self.config.require_stationary or \
            (self._motion is not None and self._motion.still(self.config))

    def _check_still(self) -> None:
        """``still`` once the arm-frame speed's upper confidence bounds are under the limits."""
        mo = self._motion
        if self._point is None and self.now - max(self.entered_at, self._depth_t) >= \
                self.config.settle_s:
            # no depth to judge by for settle_s: validating refuses it ("no-depth")
            self.fire("still", f"no valid depth for {self.config.settle_s:g} s",
                      tag=self.target_id)
            return
        if self._point is None or mo is None or not self._still():
            return
        self.fire("still", f"still in the arm frame: {mo.describe()}", tag=self.target_id,
                  speed_mm_s=round(mo.lateral, 3), bound_mm_s=round(mo.lateral_ucb, 3))

    def _moved_reason(self) -> str:
        ex, ey = self.error_px
        if not self._centred():
            return f"off centre: error ({ex:.1f}, {ey:.1f}) px"
        if self._motion is None:
            return "no arm-frame estimate (no valid depth this frame)"
        return f"tag moving in the arm frame: {self._motion.describe()}"

    def enter_validating(self) -> None:
        self._confirmed = 0

    def step_validating(self) -> None:
        if not self._see() or self._lost() or self.track is None:
            return
        tr = self.track
        self._servo()
        if not self._centred() or (self._point is not None and not self._still()):
            self.fire("moved", "just before the grasp: " + self._moved_reason(),
                      tag=self.target_id)
            return
        self._confirmed += 1
        if tr.depth is not None and tr.depth.valid and self._confirmed < self.config.confirm_frames:
            return  # one more frame: a creep that began just before "still" shows by then
        if tr.depth is None or not tr.depth.valid:
            n = 0 if tr.depth is None else tr.depth.n_valid
            self._refuse("no-depth", f"no valid depth under the tag ({n} valid pixels)", None)
            return
        p = self._point
        mo = self._motion
        arm = mo.point if mo is not None and self.config.require_stationary else p.arm_mm
        target = grasp_at(self.config, p.pixel, p.depth_mm, p.camera_mm, arm)
        lo, hi = self.config.distance_mm
        if not lo < target.distance_mm < hi:
            self._refuse("too-far-or-too-close",
                         f"too far or too close: {target.distance_mm:.0f} mm from the base "
                         f"(grasp only between {lo:g} and {hi:g} mm)", target)
            return
        wrist = self.config.servo5
        if self.config.wrist == "seed" and self.target_id in self._corners:
            corners, center = self._corners[self.target_id]
            wrist = wrist_from_corners(corners, center, **self.config.wrist_rule)
        try:
            servos = self.arm.check_target(*target.target_mm, 0.0)
        except UnreachableError as exc:
            self._refuse("unreachable", f"unreachable: {exc}", target)
            return
        s = list(servos[:5])
        s[3] = min(s[3], self.config.servo4_cap)
        self.grasp_servos = (s[0], s[1], s[2], s[3], wrist, self.config.gripper_open)
        self.target, self.wrist = target, wrist
        self.grasps += 1
        self._cycle_open = True
        self.decide("grasp", f"tag {self.target_id} at {target.distance_mm:.0f} mm, depth "
                             f"{target.depth_mm:.0f} mm, wrist {wrist:.1f} deg",
                    tag=self.target_id, servos=self.grasp_servos, **target.as_dict())
        self.arm.buzzer(self.config.buzzer_s)
        self.fire("grasp", "in view, still in the arm frame, depth valid, within reach",
                  tag=self.target_id, target_mm=target.target_mm)

    def _refuse(self, what: str, reason: str, target: GraspTarget | None) -> None:
        self.refusals.append({"t": round(self.now, 3), "what": what, "reason": reason})
        self.decide(what, reason, **(target.as_dict() if target else {}))
        self._refused = (self.now, target.arm_mm if target else None)
        self.fire("refuse", reason, tag=self.target_id)

    # -- motions -----------------------------------------------------------------------------
    def _begin(self, motion: Motion) -> None:
        self.motion = motion
        self.deadline = self.now + motion.expected_s + self.config.motion_margin_s

    def _joints(self, joints) -> None:
        self.command = tuple(float(v) for v in joints)
        self._begin(self.arm.move_joints(self.command))

    def _gripper(self, angle: float) -> None:
        if "gripper-angle" in self.arm.capabilities:
            motion = self.arm.gripper_angle(angle)
        else:
            motion = self.arm.gripper("close" if angle >= self.config.gripper_grasp else "open")
        self.command = (*self.command[:5], float(angle))
        self._begin(motion)

    def _poll(self) -> None:
        if not self.arm.is_done(self.motion):
            if self.now > self.deadline:
                self.fire("fault", f"timeout: {self.state} ({self.motion.kind}) did not finish "
                                   f"by {self.deadline - self.motion.started:.1f} s")
            return
        nxt = self._NEXT.get(self.state)
        if nxt == "placed":
            self.placed += 1
            self.decide("placed", f"tag {self.target_id} placed")
        self.fire(nxt, "")

    def enter_returning(self) -> None:
        self._joints(self.config.follow)

    def step_returning(self) -> None:
        if not self.arm.is_done(self.motion):
            if self.now > self.deadline:
                self.fire("fault", f"timeout: returning did not finish by "
                                   f"{self.deadline - self.motion.started:.1f} s")
            return
        if self._resume:
            if self._cycle_open:  # back from placing a tag: that cycle is complete
                self.cycles += 1
            self.fire("ready", "at the recognition posture")
        else:
            self.cycles += 1
            self.fire("rest", "at the recognition posture after a fault; go() to resume")
        self._cycle_open = False

    def enter_grasping_orient(self) -> None:
        self._joints((*self.command[:4], self.wrist, self.config.gripper_open))

    def enter_grasping_approach(self) -> None:
        self._joints(self.grasp_servos)

    def enter_grasping_close(self) -> None:
        self._gripper(self.config.gripper_grasp)

    def enter_grasping_lift(self) -> None:
        c = list(self.command)
        c[1] = self.config.lift_servo2
        self._joints(c)

    def enter_placing_carry(self) -> None:
        self._joints((*self.config.place[:5], self.config.gripper_grasp))

    def enter_placing_release(self) -> None:
        self._gripper(self.config.gripper_release)

    def enter_placing_retreat(self) -> None:
        c = list(self.command)
        c[1] = self.config.after_release_servo2
        self._joints(c)

    def step_grasping(self) -> None:
        self._poll()

    def step_placing(self) -> None:
        self._poll()

    # -- faults ------------------------------------------------------------------------------
    def on_fault(self) -> None:
        self._resume = False  # after a recovery the machine waits in idle for go()

    def summary(self) -> dict[str, Any]:
        """Grasps, places, refusals with reasons, the last target and the current state."""
        return {"state": self.state, "grasps": self.grasps, "placed": self.placed,
                "refusals": list(self.refusals), "fault": self.fault_reason,
                "target": self.target.as_dict() if self.target else None,
                "error_px": None if self.error_px is None else
                [round(v, 2) for v in self.error_px]}


def sim_config(**overrides: Any) -> TrackConfig:
    """The seed's configuration for the simulator (``hal.simtrack``): no per-unit offsets or
    empirical z correction (the simulated servos are exact), the grasp 20 mm below the tag's
    face (the middle of a 40 mm block), and a recognition posture that looks down at the table
    (the seed's follow posture looks ahead, at a block held in the hand)."""
    kw: dict[str, Any] = dict(offset_mm=(0.0, 0.0, 0.0), z_gain=0.0, grasp_below_top_mm=20.0,
                              follow=SIM_FOLLOW)
    kw.update(overrides)
    return TrackConfig.from_preset(**kw)


#: the image Jacobian's forward-difference step (deg), as ``armsm.servo.image_jacobian``'s
JACOBIAN_H_DEG = 0.5

#: a recognition posture looking about 65 deg down at the table, ~240 mm in front of the base
SIM_FOLLOW = (90.0, 75.0, 20.0, 20.0, 90.0, 30.0)

__all__ = ["GraspTarget", "SIM_FOLLOW", "TrackAndGrasp", "TrackConfig", "locate", "sim_config"]
