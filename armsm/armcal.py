"""The arm calibrates the camera (``armsm calibrate arm``): the machine that carries a tag on the
end effector through a set of poses in front of the fixed camera and collects what the camera
saw there (``calib.armcal.PoseSample``); ``calib.armcal.calibrate_with_arm`` turns that into the
table calibration ``armsm pick`` reads.

    idle ──start──▶ moving ──arrived──▶ settling ──settled──▶ capturing ──captured──┐
                      ▲  │ (no pose left)                                            │
                      │  └──finished──▶ returning ──returned──▶ done                 │
                      └──────────────────────────────────────────────────────────────┘
    fault (any state): halt the arm, clear its alarms, stopped. stop (Ctrl-C): stopped.

Every pose is checked with ``arm.check_target`` before the first motion (unreachable ones are
skipped with the arm's reason, a ``skip`` decision) and with ``arm.check_move`` from where the arm
will be just before its move (movj), so nothing unreachable is ever sent. At each pose the machine
waits ``settle_s`` (clock seconds) after the motion, reads the pose the arm reports and detects
the tags in ``frames_per_pose`` frames. ``on_skip(pose, reason)`` is called for each skipped
pose and ``on_pose(sample, index, total)`` after each visited one (the CLI's progress lines); an
exception there, Ctrl-C included, ends the run, and the run loop (``armsm.run.run``, which drives
this machine like every other) halts the arm. At the end the arm goes back to where it started.

Frames and units: arm frame mm (x forward, y left, z up), r and angles in degrees, raw pixels.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from armsm.core import EventLog
from armsm.tables import ARMCAL
from armsm.visits import PoseVisits
from calib.armcal import PlannedPose, PoseSample, plan_poses
from hal.arm import Arm
from hal.clock import Clock
from hal.errors import UnreachableError
from vision.detect import DetectorConfig, TagDetector


@dataclass
class ArmCalConfig:
    """How the arm calibration moves and looks (each field documented where declared)."""

    #: the poses to visit (default: ``calib.armcal.plan_poses()`` with the fields below)
    poses: list[PlannedPose] | None = None
    #: the rectangle (x_min, x_max, y_min, y_max) of the arm frame the grid covers (mm)
    area_mm: tuple[float, float, float, float] = (180.0, 280.0, -120.0, 120.0)
    #: grid points along x and along y
    grid: tuple[int, int] = (4, 3)
    #: tool heights (arm-frame z, mm); two or more, all clear of the table
    heights_mm: tuple[float, ...] = (0.0, 50.0)
    #: wrist angles relative to the arm's direction at each point (deg; J4 on a Magician)
    wrist_deg: tuple[float, ...] = (-60.0, 0.0, 60.0)
    #: wait this long after each motion before looking (s, clock): the arm and the image settle
    settle_s: float = 0.3
    #: frames whose detections are averaged at each pose
    frames_per_pose: int = 1
    #: the detector (full resolution, no blur: blur loses small tags on real photos, and
    #: ``min_white_black_diff`` 10 keeps it fast on noisy images)
    detector: DetectorConfig = field(default_factory=lambda: DetectorConfig(quad_decimate=1.0))
    #: a motion may take its expected time plus this (s)
    motion_margin_s: float = 10.0
    #: no frame for this long (s) while capturing is a fault
    camera_timeout_s: float = 2.0

    def planned(self) -> list[PlannedPose]:
        """The poses to visit."""
        if self.poses is not None:
            return list(self.poses)
        return plan_poses(self.area_mm, self.grid, self.heights_mm, self.wrist_deg)


class ArmCalibration(PoseVisits):
    """The machine of the module docstring. ``samples``: one ``calib.armcal.PoseSample`` per
    visited pose; ``skipped``: (pose name, reason) of poses not visited."""

    # the tables: armsm/tables.py (ARMCAL)
    NAME: ClassVar[str] = ARMCAL.NAME
    INITIAL: ClassVar[str] = ARMCAL.INITIAL
    STATES: ClassVar[list] = ARMCAL.STATES
    TRANSITIONS: ClassVar[list] = ARMCAL.TRANSITIONS
    RECOVERY_STATE: ClassVar[str] = "stopped"

    def __init__(self, arm: Arm, config: ArmCalConfig | None = None, *,
                 clock: Clock | None = None, log: EventLog | None = None,
                 on_pose: Callable[[PoseSample, int, int], Any] | None = None,
                 on_skip: Callable[[PlannedPose, str], Any] | None = None) -> None:
        self.config = config or ArmCalConfig()
        super().__init__(clock or arm.clock, log, motion_margin_s=self.config.motion_margin_s,
                         camera_timeout_s=self.config.camera_timeout_s)
        if self.config.frames_per_pose < 1:
            raise ValueError("frames_per_pose must be at least 1")
        if not self.config.settle_s >= 0:
            raise ValueError("settle_s must be >= 0")
        self.arm = arm
        self.on_pose, self.on_skip = on_pose, on_skip
        self.poses: list[PlannedPose] = self.config.planned()
        self.samples: list[PoseSample] = []
        self.skipped: list[tuple[str, str]] = []
        self.image_size: tuple[int, int] | None = None
        self.detector = TagDetector(self.config.detector)
        self._todo: list[PlannedPose] = []
        self._current: PlannedPose | None = None
        self._where: tuple[float, ...] = ()
        self._start: tuple[float, ...] = ()
        self._frames: list[list] = []

    # -- the summary the run loop reports ---------------------------------------------------
    def summary(self) -> dict:
        seen: dict[int, int] = {}
        for s in self.samples:
            for tid in s.tags:
                seen[tid] = seen.get(tid, 0) + 1
        return {"poses": len(self.poses), "visited": len(self.samples),
                "skipped": [{"name": n, "reason": r} for n, r in self.skipped],
                "tags_seen": {str(k): v for k, v in sorted(seen.items())}}

    def _skip(self, pose: PlannedPose, why: str) -> None:
        self.skipped.append((pose.name, why))
        self.decide("skip", f"{pose}: {why}", skip={"name": pose.name, "reason": why})
        if self.on_skip is not None:
            self.on_skip(pose, why)

    # -- states ---------------------------------------------------------------------------------
    def step_idle(self) -> None:
        p = self.arm.pose()
        self._start = self._where = (p.x, p.y, p.z, p.r)
        for pose in self.poses:  # every target checked before anything moves
            try:
                self.arm.check_target(*pose.target)
            except UnreachableError as exc:
                self._skip(pose, str(exc))
            else:
                self._todo.append(pose)
        self.fire("start", f"{len(self._todo)} of {len(self.poses)} poses reachable")

    def enter_moving(self) -> None:
        while self._todo:
            pose = self._todo.pop(0)
            try:
                self.arm.check_move(self._where, pose.target, "movj")
            except UnreachableError as exc:
                self._skip(pose, str(exc))
                continue
            self._current = pose
            self.begin_motion(self.arm.move_to(*pose.target, mode="movj"))
            self._where = pose.target
            return
        self.fire("finished", f"{len(self.samples)} poses visited, {len(self.skipped)} skipped")

    def enter_capturing(self) -> None:
        self._frames = []
        self.restart_camera_timeout()

    def step_capturing(self) -> None:
        frame = self.frame_or_timeout("capturing a calibration pose")
        if frame is None:
            return
        self.image_size = (int(frame.image.shape[1]), int(frame.image.shape[0]))
        self._frames.append(self.detector.detect(frame.image))
        if len(self._frames) < self.config.frames_per_pose:
            return
        p = self.arm.pose()
        found: dict[int, list[np.ndarray]] = {}
        for dets in self._frames:
            for d in dets:
                found.setdefault(int(d.id), []).append(np.asarray(d.corners, float))
        sample = PoseSample(self._current.name, (p.x, p.y, p.z, p.r),
                            {tid: np.mean(cs, axis=0) for tid, cs in found.items()})
        self.samples.append(sample)
        if self.on_pose is not None:
            self.on_pose(sample, len(self.samples), len(self.samples) + len(self._todo))
        self.fire("captured", self._current.name)

    def enter_returning(self) -> None:
        try:
            self.arm.check_move(self._where, self._start, "movj")
        except UnreachableError as exc:
            self.decide("stay", f"not returning to the start: {exc}")
            self.fire("returned", "stayed")
            return
        self.begin_motion(self.arm.move_to(*self._start, mode="movj"))

    def step_returning(self) -> None:
        if self.motion_finished():
            self.fire("returned", "back at the start")

    def enter_done(self) -> None:
        self.cycles += 1


def run_arm_calibration(arm: Arm, camera: Any, config: ArmCalConfig | None = None, *,
                        on_pose: Callable[[PoseSample, int, int], Any] | None = None,
                        on_skip: Callable[[PlannedPose, str], Any] | None = None,
                        log: EventLog | None = None, max_time: float | None = None,
                        fps: float = 30.0) -> tuple[ArmCalibration, Any]:
    """Visit the poses with ``arm`` and ``camera`` (``hal.camera.Camera``) under the run loop;
    returns the machine (``samples``, ``skipped``, ``image_size``) and the run's
    ``armsm.run.RunResult`` (``ok``; ``reason`` ``interrupted`` after Ctrl-C, the arm halted)."""
    from armsm.run import run

    machine = ArmCalibration(arm, config, log=log, on_pose=on_pose, on_skip=on_skip)
    limit = max_time if max_time is not None else 120.0 + 30.0 * max(1, len(machine.poses))
    result = run(machine, camera, until="cycle", max_time=limit, fps=fps)
    return machine, result


def describe(sample: PoseSample, tag_id: int | None) -> str:
    """One progress line's description of what a pose saw."""
    others = sorted(t for t in sample.tags if t != tag_id)
    if tag_id is None:
        tags = f"tags {', '.join(map(str, sorted(sample.tags))) or 'none'}"
    else:
        tags = ("tag seen" if tag_id in sample.tags else "tag NOT seen") + \
            f"; table tags {', '.join(map(str, others)) or 'none'}"
    x, y, z, r = (round(v, 1) + 0.0 for v in sample.pose)  # no "-0.0"
    return f"{sample.name} at ({x:.1f}, {y:.1f}, {z:.1f}, r {r:.1f}): {tags}"

