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
it lives). When the tag is detected in a frame it is *located in the arm frame*
(``armsm.grasp``): the raw detection centre + the depth under the track -> camera point
(intrinsics) -> arm frame with FK of the joints the arm **had** when the frame was exposed and
the hand-eye transform (``armsm.wristcam``). The joints are read back once a frame and logged
with their clock time, and interpolated to the frame's exposure (``armsm.joints``).

The collaborators, each in its own module: the visual servo that centres the tag
(``armsm.visualservo``: image Jacobian from FK with feed-forward, or the vendor PIDs), the
arm-frame stillness fit that decides when the tag rests (``armsm.stillness``), and the grasp
validation (``armsm.grasp``: depth, distance gate, wrist angle, IK). The machine holds the
states, their handlers and the glue between them; its configuration is
``armsm.trackconfig.TrackConfig``.

The grasp decision is not a frame count and does not wait for the servo: it fits the tag's
arm-frame position over the last ``settle_s`` and requires the upper confidence bounds of its
speed under ``still_mm_s`` across the view and ``still_axial_mm_s`` along it, no recent creep,
and ``confirm_frames`` confirming frames (``armsm.stillness``).

``centred`` (tracking -> settling): the track within ``decide_tol_px`` of the image centre. The
grasp point comes from pixel + depth + FK, not from the tag being at the centre (the seed centred
to 2 px because it had no such computation), so the tolerance is only what the geometry needs:
the whole block (40 mm: 60-110 px at 180-300 mm, more closer) stays well inside the 640 x 480
frame, so corners, wrist angle and the depth window under the centre are whole, and the point
stays near the optical axis where the undistorted intrinsics used by ``locate`` are accurate.
``still`` (settling -> validating) as above. ``validating`` (next frame) re-checks the
tolerance and stillness, then validates the grasp (``armsm.grasp.validate_grasp``: depth
valid, the distance gate, the wrist angle from the corners, IK); the grasp target is the
fitted arm-frame point at this frame (its depth averaged over the window). No depth for
``settle_s``: ``still`` too, and validating refuses it. Any refusal goes back to tracking with
its reason and holds off for ``retry_s`` unless the tag moves by ``retry_move_mm``. Tag lost in
tracking/settling/validating: searching (during grasping/placing the motion goes on). Units:
mm, degrees, seconds, pixels; the arm frame is the DOFBOT's (+y front).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

from armsm.core import EventLog, MachineBase
from armsm.grasp import Grasp, GraspTarget, Refusal, locate, locate_at, validate_grasp
from armsm.joints import JointHistory
from armsm.servo import pixel_error
from armsm.stillness import ArmMotion, StillnessTracker
from armsm.tables import TRACK, TRACK_LOOKING
from armsm.trackconfig import SIM_FOLLOW, TrackConfig, sim_config
from armsm.visualservo import VisualServo
from armsm.wristcam import Pose, WristCamera, optical_axis
from hal.arm import Arm
from hal.clock import Clock
from hal.dofbot.kinematics import DofbotKinematics
from vision.pipeline import VisionStep


class TrackAndGrasp(MachineBase):
    """The track-and-grasp machine; see the module docstring. Embed it as::

        m = TrackAndGrasp(arm, TrackConfig.from_preset(), clock=clock)
        m.go()
        for frame in camera:   # hal.camera.CameraFrame with depth, or None
            m.step(frame)
    """

    # the tables: armsm/tables.py (TRACK)
    NAME: ClassVar[str] = TRACK.NAME
    INITIAL: ClassVar[str] = TRACK.INITIAL
    STATES: ClassVar[list] = TRACK.STATES
    TRANSITIONS: ClassVar[list] = TRACK.TRANSITIONS
    #: the states that follow the tag (and may lose it)
    LOOKING: ClassVar[list] = TRACK_LOOKING
    RECOVERY_STATE: ClassVar[str] = "returning"
    #: the trigger that follows each motion state once its motion is done
    AFTER_MOTION: ClassVar[dict] = {
        "grasping_orient": "approach", "grasping_approach": "grip", "grasping_close": "lift",
        "grasping_lift": "carry", "placing_carry": "release", "placing_release": "retreat",
        "placing_retreat": "placed",
    }

    def __init__(self, arm: Arm, config: TrackConfig | None = None, *,
                 clock: Clock | None = None, log: EventLog | None = None,
                 kinematics: DofbotKinematics | None = None, vision: Any = None) -> None:
        self.config = cfg = config or TrackConfig.from_preset()
        super().__init__(clock or arm.clock, log, cfg.timeouts,
                         motion_margin_s=cfg.motion_margin_s,
                         camera_timeout_s=cfg.camera_timeout_s)
        self.arm = arm
        self.kin = kinematics or arm.kin or DofbotKinematics()
        self.vision = vision or VisionStep(cfg.vision)
        #: the collaborators: the wrist camera's geometry, the joint read-backs, the visual
        #: servo and the tag's arm-frame stillness
        self.wrist_camera = WristCamera(self.kin, cfg.hand_eye_rx_deg, cfg.hand_eye_t_mm,
                                        cfg.camera, hand_eye=cfg.hand_eye())
        self.joint_history = JointHistory(cfg.joint_history_s)
        self.visual_servo = VisualServo(cfg, self.wrist_camera)
        self.stillness = StillnessTracker(cfg)
        #: the six servo angles last commanded (deg)
        self.command: tuple[float, ...] = tuple(cfg.follow)
        #: the followed tag's id, its track at this frame (None: not seen in it), the vision
        #: step's result, and the detection's offset from the image centre (u, v px)
        self.target_id: Any = None
        self.track: Any = None
        self.result: Any = None
        self.error_px: tuple[float, float] | None = None
        #: the last grasp: its target, the approach's servo angles and the wrist angle (deg)
        self.target: GraspTarget | None = None
        self.grasp_servos: tuple[float, ...] = ()
        self.wrist = cfg.servo5
        self.grasps = 0
        self.placed = 0
        self.refusals: list[dict] = []
        self._resume = True
        self._cycle_open = False  # a tag was grasped since the last return
        self._frame_t: float | None = None  # exposure time of the last frame seen (s)
        self._seen_t = self.now  # clock time the tag was last seen
        self._corners: dict[Any, tuple] = {}  # tag id -> (corners, centre) px, last seen
        self._refused: tuple[float, tuple[float, float, float] | None] | None = None
        self._joints: tuple[float, ...] | None = None  # read back at this frame (deg)
        self._camera_now: Pose | None = None  # camera pose at those joints
        self._camera_at_frame: Pose | None = None  # camera pose at the frame's exposure
        self._pixel: tuple[float, float] | None = None  # the tag's detection centre (px)
        self._point: GraspTarget | None = None  # the tag located at this frame
        self._last_depth_mm = cfg.servo_depth_mm
        self._depth_t = -math.inf  # exposure time of the last valid depth (s)
        self._confirmed = 0

    # -- public control and state ------------------------------------------------------------
    @property
    def tag_motion(self) -> ArmMotion | None:
        """The tag's arm-frame motion over the stillness window at the latest frame (what the
        grasp decision reads), or None while there is too little of it."""
        return self.stillness.motion

    @property
    def tag_location(self) -> GraspTarget | None:
        """The followed tag located in the arm frame at the latest frame it was seen in with
        a valid depth (pixel, depth, camera and arm-frame points in mm), or None."""
        return self._point

    @property
    def anchor(self) -> tuple[float, ...]:
        """The posture (six servo angles, deg) where tracking began (the servo's origin)."""
        return self.visual_servo.anchor

    def go(self) -> None:
        """Start: move to the recognition posture, then search for a tag."""
        self.now = self.clock.now()
        self._resume = True
        self.fire("start", "go")
        self._run_entries()

    # -- looking: vision every frame ---------------------------------------------------------
    def _see(self) -> bool:
        """Run vision on this frame; False when there was none (camera timeout -> fault) or it
        was not newer than the last. Sets ``track`` (the followed tag's track or None) and,
        when the tag was detected in this frame, locates it in the arm frame (``_observe``).
        A detection the tracker gated out (its model has the camera still; the arm's own moves
        break that) still steers the servo, but nothing is judged from it."""
        f = self.frame_or_timeout()
        if f is None:
            return False
        t = float(f.timestamp)
        if self._frame_t is not None and not t > self._frame_t:
            return False  # a repeated or out-of-order frame: nothing new
        self._frame_t = t
        self.result = res = self.vision.step(f.image, t, getattr(f, "depth", None))
        self._pixel = None
        for d in res.detections:
            self._corners[d.id] = (d.corners, d.center)
        tracks = {tr.tag_id: tr for tr in res.tracks}
        if self.target_id not in tracks:
            self.target_id = min(tracks) if tracks else None
        self.track = tracks.get(self.target_id)
        det = next((d for d in res.detections if d.id == self.target_id), None)
        gated = None
        if self.track is not None and self.track.missed > 0:
            # coasting on its prediction: not seen in this frame
            if det is not None:
                gated = tuple(det.center)
            self.track = None
        if self.track is not None:
            self._seen_t = self.now
            self._pixel = tuple(det.center) if det is not None else tuple(self.track.center)
            # the error is the detection's: the track's filtered centre lags the image motion
            # that the arm itself causes
            self.error_px = pixel_error(self._pixel, self.config.image_centre_px)
            self._observe(t)
        elif gated is not None and self.state in self.LOOKING:
            self._pixel = gated
            self.error_px = pixel_error(gated, self.config.image_centre_px)
            self._read_joints(t)
            self._point = self.stillness.motion = None
            self._servo()
        return True

    def _read_joints(self, t: float) -> None:
        """Read the joints back (where the arm is now, what the servo starts from), log them
        and pose the camera now and at the frame's exposure ``t`` (``armsm.joints``: the joints
        interpolated there, else this read-back)."""
        q = tuple(map(float, self.arm.joints()))
        now = self.clock.now()
        cam = self.wrist_camera
        self._joints = q
        self._camera_now = pose = cam.pose(q)
        history = self.joint_history
        history.add(now, q)
        at_frame = history.at(t)
        self._camera_at_frame = pose if at_frame is None else cam.pose(at_frame)

    def _observe(self, t: float) -> None:
        """Locate the tag in the arm frame at this frame (``armsm.grasp.locate_at``: the raw
        detection centre, the depth under the track and the camera at the frame's exposure)
        and add it to the stillness window (``armsm.stillness``)."""
        tr = self.track
        self._read_joints(t)
        pose = self._camera_at_frame
        self._point = None
        if tr.depth is not None and tr.depth.valid:
            self._last_depth_mm = float(tr.depth.mm)
            self._depth_t = t
            self._point = locate_at(self.config, pose, self._pixel, tr.depth.mm)
            self.stillness.update(tr.serial, t, self._point.arm_mm, optical_axis(pose))
        else:
            self.stillness.update(tr.serial, t, None, None)

    def _servo(self) -> None:
        """One visual-servo step on this frame (``armsm.visualservo``); the joints it gives,
        if any, are sent. Without depth in this frame the Jacobian law aims at the tag's pixel
        at the last valid depth, with no feed-forward."""
        cfg = self.config
        q, aim, lead = self._joints, None, None
        if q is not None and cfg.servo == "jacobian":
            p = self._point
            if p is not None:
                aim, lead = p.arm_mm, self.stillness.lead
            else:
                aim = locate_at(cfg, self._camera_at_frame, self._pixel,
                                self._last_depth_mm).arm_mm
        joints = self.visual_servo.step(self._frame_t, self.error_px, self.command, q,
                                        self._camera_now, aim, lead)
        if joints is not None:
            self.arm.move_joints(joints)
            self.command = joints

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

    def _still(self) -> bool:
        mo = self.stillness.motion
        return not self.config.require_stationary or (mo is not None and mo.still(self.config))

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

    def _check_still(self) -> None:
        """``still`` once the arm-frame speed's upper confidence bounds are under the limits."""
        mo = self.stillness.motion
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
        if self.stillness.motion is None:
            return "no arm-frame estimate (no valid depth this frame)"
        return f"tag moving in the arm frame: {self.stillness.motion.describe()}"

    # -- the looking states ------------------------------------------------------------------
    def enter_searching(self) -> None:
        self.vision.reset()
        self._frame_t = None
        self.target_id, self.track = None, None
        self.restart_camera_timeout()
        self.stillness.reset()

    def step_searching(self) -> None:
        if self._see() and self.track is not None:
            self.fire("found", f"tag {self.track.tag_id} tracked", tag=self.track.tag_id,
                      center=self.track.center)

    def enter_tracking(self) -> None:
        self.visual_servo.reset(self.command)

    def step_tracking(self) -> None:
        if not self._see() or self._lost() or self.track is None:
            return
        self._servo()
        if self._centred() and not self._holding_off():
            self.fire("centred", f"error ({self.error_px[0]:.1f}, {self.error_px[1]:.1f}) px, "
                                 f"within {self.config.decide_tol_px:g} px", tag=self.target_id)
            self._check_still()  # the window is already full when the tag was still before

    def step_settling(self) -> None:
        if not self._see() or self._lost() or self.track is None:
            return
        self._servo()
        if not self._centred():
            self.fire("moved", self._moved_reason(), tag=self.target_id)
            return
        self._check_still()

    def enter_validating(self) -> None:
        self._confirmed = 0

    def step_validating(self) -> None:
        if not self._see() or self._lost() or self.track is None:
            return
        depth = self.track.depth
        self._servo()
        if not self._centred() or (self._point is not None and not self._still()):
            self.fire("moved", "just before the grasp: " + self._moved_reason(),
                      tag=self.target_id)
            return
        self._confirmed += 1
        if depth is not None and depth.valid and self._confirmed < self.config.confirm_frames:
            return  # one more frame: a creep that began just before "still" shows by then
        outcome = validate_grasp(self.config, depth, self._point, self.stillness.motion,
                                 self._corners.get(self.target_id), self.arm.check_target)
        if isinstance(outcome, Refusal):
            self._refuse(outcome)
        else:
            self._grasp(outcome)

    def _grasp(self, grasp: Grasp) -> None:
        """Decide the grasp: record it, sound the buzzer and start grasping."""
        target = grasp.target
        self.target, self.wrist, self.grasp_servos = target, grasp.wrist, grasp.servos
        self.grasps += 1
        self._cycle_open = True
        self.decide("grasp", f"tag {self.target_id} at {target.distance_mm:.0f} mm, depth "
                             f"{target.depth_mm:.0f} mm, wrist {grasp.wrist:.1f} deg",
                    tag=self.target_id, servos=self.grasp_servos, **target.as_dict())
        self.arm.buzzer(self.config.buzzer_s)
        self.fire("grasp", "in view, still in the arm frame, depth valid, within reach",
                  tag=self.target_id, target_mm=target.target_mm)

    def _refuse(self, refusal: Refusal) -> None:
        """Record the refusal, hold off (``retry_s``/``retry_move_mm``), back to tracking."""
        target = refusal.target
        self.refusals.append({"t": round(self.now, 3), "what": refusal.what,
                              "reason": refusal.reason})
        self.decide(refusal.what, refusal.reason, **(target.as_dict() if target else {}))
        self._refused = (self.now, target.arm_mm if target else None)
        self.fire("refuse", refusal.reason, tag=self.target_id)

    # -- motions -----------------------------------------------------------------------------
    def _move_joints(self, joints: tuple[float, ...] | list[float]) -> None:
        self.command = tuple(float(v) for v in joints)
        self.begin_motion(self.arm.move_joints(self.command))

    def _gripper(self, angle: float) -> None:
        if "gripper-angle" in self.arm.capabilities:
            motion = self.arm.gripper_angle(angle)
        else:
            motion = self.arm.gripper("close" if angle >= self.config.gripper_grasp else "open")
        self.command = (*self.command[:5], float(angle))
        self.begin_motion(motion)

    def enter_returning(self) -> None:
        self._move_joints(self.config.follow)

    def step_returning(self) -> None:
        if not self.motion_finished():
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
        self._move_joints((*self.command[:4], self.wrist, self.config.gripper_open))

    def enter_grasping_approach(self) -> None:
        self._move_joints(self.grasp_servos)

    def enter_grasping_close(self) -> None:
        self._gripper(self.config.gripper_grasp)

    def enter_grasping_lift(self) -> None:
        c = list(self.command)
        c[1] = self.config.lift_servo2
        self._move_joints(c)

    def enter_placing_carry(self) -> None:
        self._move_joints((*self.config.place[:5], self.config.gripper_grasp))

    def enter_placing_release(self) -> None:
        self._gripper(self.config.gripper_release)

    def enter_placing_retreat(self) -> None:
        c = list(self.command)
        c[1] = self.config.after_release_servo2
        self._move_joints(c)

    def step_grasping(self) -> None:
        self._next_after_motion()

    def step_placing(self) -> None:
        self._next_after_motion()

    def _next_after_motion(self) -> None:
        """Once this state's motion is done, fire the trigger that follows it."""
        if not self.motion_finished():
            return
        nxt = self.AFTER_MOTION[self.state]
        if nxt == "placed":
            self.placed += 1
            self.decide("placed", f"tag {self.target_id} placed")
        self.fire(nxt, "")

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


__all__ = ["GraspTarget", "SIM_FOLLOW", "TrackAndGrasp", "TrackConfig", "locate", "sim_config"]
