"""Locating the followed tag in the arm frame and validating the grasp of it (``armsm.track``).

Locating: the tag's pixel (its raw detection centre) + the depth under its track (mm along the
optical axis) -> camera point (the intrinsics) -> arm frame (the camera pose from FK of the
joints the arm had at the frame's exposure and the hand-eye transform) -> grasp point: plus
``offset_mm``, z corrected by ``(hypot(x, y) - z_ref_radius_mm) * z_gain`` and lowered by
``grasp_below_top_mm`` (the tag is on the block's top face).

Validating (the machine's ``validating`` state, after the tag was centred and still):
depth (valid), the distance gate (``distance_mm``, exclusive; else "too far or too close"), the
wrist angle from the tag's corners (``wrist="seed"``; else ``servo5``), and IK
(``arm.check_target``). The grasp target is the fitted arm-frame point at this frame (the
stillness fit's, whose depth is averaged over the window), or the frame's own point without
the stillness requirement. The result is a ``Grasp`` (target, the six servo angles of the
approach) or a ``Refusal`` with what failed and why; the machine goes back to tracking with a
refusal's reason.

Units: mm, degrees, pixels; the arm frame is the DOFBOT's (+y front, z up). ``config`` below is
an ``armsm.trackconfig.TrackConfig``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from armsm.servo import wrist_from_corners
from hal.dofbot.kinematics import DofbotKinematics, hand_eye_pair
from hal.errors import UnreachableError

if TYPE_CHECKING:
    from armsm.stillness import ArmMotion
    from armsm.trackconfig import TrackConfig
    from armsm.wristcam import Pose


@dataclass(frozen=True)
class GraspTarget:
    """A located tag: ``pixel`` (u, v px), ``depth_mm`` (along the optical axis), the camera
    point ``camera_mm`` (optical frame, mm) and the arm-frame point ``arm_mm`` (mm), the grasp
    point ``target_mm`` after offsets and corrections (mm, DOFBOT frame), and its horizontal
    distance from the base ``distance_mm``."""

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


def locate(config: TrackConfig, kin: DofbotKinematics, joints: Sequence[float],
           pixel: Sequence[float], depth_mm: float,
           camera: np.ndarray | None = None) -> GraspTarget:
    """Pixel + depth (mm along the optical axis) -> camera point (intrinsics) -> arm frame (FK
    of the servo angles ``joints`` (deg) and the hand-eye transform; or the 4 x 4 ``camera``
    pose, mm, when given) -> grasp point (offsets, z correction)."""
    cam = camera if camera is not None else kin.camera_matrix(joints, config.hand_eye())
    return locate_at(config, hand_eye_pair(cam), pixel, depth_mm)


def locate_at(config: TrackConfig, pose: Pose, pixel: Sequence[float],
              depth_mm: float) -> GraspTarget:
    """``locate`` with the camera pose as a (rotation, origin mm) pair of plain floats
    (``armsm.wristcam``): what the machine runs every frame."""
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


def grasp_at(config: TrackConfig, pixel: Sequence[float], depth_mm: float,
             camera_mm: Sequence[float], arm_mm: Sequence[float]) -> GraspTarget:
    """The grasp target for the arm-frame point ``arm_mm`` (mm; offsets, z correction), with
    the ``pixel``, ``depth_mm`` and camera point ``camera_mm`` it was located from."""
    pa = (float(arm_mm[0]), float(arm_mm[1]), float(arm_mm[2]))
    off = config.offset_mm
    x, y, zz = pa[0] + float(off[0]), pa[1] + float(off[1]), pa[2] + float(off[2])
    dist = math.hypot(x, y)
    zz = zz + (dist - config.z_ref_radius_mm) * config.z_gain - config.grasp_below_top_mm
    return GraspTarget((float(pixel[0]), float(pixel[1])), float(depth_mm),
                       tuple(float(c) for c in camera_mm[:3]), pa, (x, y, zz), dist)


@dataclass(frozen=True)
class Grasp:
    """A validated grasp: the ``target``, the ``wrist`` angle (servo 5, deg) and ``servos``,
    the six servo angles (deg) of the approach: IK's servos 1-4 (servo 4 capped at
    ``servo4_cap``), the wrist, the gripper open."""

    target: GraspTarget
    wrist: float
    servos: tuple[float, ...]


@dataclass(frozen=True)
class Refusal:
    """A grasp refused: ``what`` failed (``no-depth``, ``too-far-or-too-close``,
    ``unreachable``), the ``reason`` in words, and the ``target`` when it got that far."""

    what: str
    reason: str
    target: GraspTarget | None = None


def validate_grasp(config: TrackConfig, depth: Any, located: GraspTarget | None,
                   motion: ArmMotion | None, corners: tuple | None,
                   check_target: Callable[..., Sequence[float]]) -> Grasp | Refusal:
    """Validate the grasp of the tag seen in this frame: ``depth`` is the depth reading under
    its track (``vision.depth`` result with ``valid`` and ``n_valid``, or None), ``located``
    the tag located at this frame (``locate_at``; present whenever the depth is valid),
    ``motion`` its arm-frame motion over the stillness window (its fitted point is the target
    when ``require_stationary``), ``corners`` the tag's (corners, centre) px for the wrist
    angle (None: ``servo5``), ``check_target(x, y, z, pitch)`` the arm's IK check (servo
    angles, or ``UnreachableError``). Other arm errors propagate."""
    if depth is None or not depth.valid:
        n = 0 if depth is None else depth.n_valid
        return Refusal("no-depth", f"no valid depth under the tag ({n} valid pixels)")
    p = located
    arm_mm = motion.point if motion is not None and config.require_stationary else p.arm_mm
    target = grasp_at(config, p.pixel, p.depth_mm, p.camera_mm, arm_mm)
    lo, hi = config.distance_mm
    if not lo < target.distance_mm < hi:
        return Refusal("too-far-or-too-close",
                       f"too far or too close: {target.distance_mm:.0f} mm from the base "
                       f"(grasp only between {lo:g} and {hi:g} mm)", target)
    wrist = config.servo5
    if config.wrist == "seed" and corners is not None:
        wrist = wrist_from_corners(corners[0], corners[1], **config.wrist_rule)
    try:
        servos = check_target(*target.target_mm, 0.0)
    except UnreachableError as exc:
        return Refusal("unreachable", f"unreachable: {exc}", target)
    s = list(servos[:5])
    s[3] = min(s[3], config.servo4_cap)
    return Grasp(target, wrist, (s[0], s[1], s[2], s[3], wrist, config.gripper_open))
