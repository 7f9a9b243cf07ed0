"""The DOFBOT's wrist camera calibrates itself (``armsm calibrate hand-eye``): the machine that
finds a tag fixed on the table, plans a set of views of it (``calib.handeye.plan_views``), visits
them and collects what the camera saw at each (``calib.handeye.HandEyeView``);
``calib.handeye.solve_hand_eye`` turns that into the camera-to-wrist transform that
``armsm track --hand-eye`` reads.

    idle ──start──▶ locating ──located──▶ moving ──arrived──▶ settling ──settled──▶ capturing
                      │                     ▲  │ (no view left)                          │
                      │ not_found           │  └──finished──▶ returning ──returned──▶ done
                      ▼                     └──────────────── captured ─────────────────┘
                   returning
    fault (any state): halt the arm, clear its alarms, stopped. stop (Ctrl-C): stopped.

Locating: at the start posture the machine waits ``settle_s``, detects the tag in up to
``locate_frames`` frames and puts it in the arm frame with the seed's hand-eye transform (or
``config.hand_eye``): the views are planned around it, so the tag need not be placed anywhere in
particular, only in view. Each view: a joint move (checked by the arm before it is sent; one it
refuses is skipped with the arm's reason), ``settle_s`` of clock time, then ``frames_per_view``
frames whose tag corners are averaged, with the joints the arm reads back. ``on_view(view,
index, total)`` is called after each visited view and ``on_skip(view, reason)`` for each one
skipped (the CLI's progress lines); an exception there, Ctrl-C included, ends the run, and the
run loop (``armsm.run.run``) halts the arm. At the end the arm goes back to the start posture.
The machine never sleeps: one step per frame.

Frames and units: DOFBOT servo angles (deg), the DOFBOT arm frame (mm), raw pixels.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from armsm.core import EventLog
from armsm.tables import HANDEYE
from armsm.visits import PoseVisits
from calib.handeye import HandEyeView, PlannedView, plan_views, tag_object_points
from hal.arm import Arm
from hal.camerainfo import CameraModel
from hal.clock import Clock
from hal.dofbot.kinematics import DofbotKinematics, hand_eye_matrix
from hal.errors import UnreachableError
from vision.detect import DetectorConfig, TagDetector


@dataclass
class HandEyeConfig:
    """How the hand-eye calibration looks and moves (each field documented where declared)."""

    #: the wrist camera (raw pixels) and the tag's black-square edge (mm)
    camera: CameraModel
    tag_size_mm: float
    #: the tag to use (default: the one tag in view at the start)
    tag_id: int | None = None
    #: the hand-eye transform the views are planned with (4 x 4, mm; default the seed's)
    hand_eye: np.ndarray = field(default_factory=hand_eye_matrix)
    #: the views to visit (default: planned around the tag found at the start)
    views: list[PlannedView] | None = None
    #: how many views to plan
    count: int = 80
    #: wait this long after each motion before looking (s, clock)
    settle_s: float = 0.5
    #: frames whose corners are averaged at each view
    frames_per_view: int = 2
    #: frames tried at the start posture to find the tag
    locate_frames: int = 10
    #: the detector (full resolution, no blur: blur loses small tags on real photos, and
    #: ``min_white_black_diff`` 10 keeps it fast on noisy images)
    detector: DetectorConfig = field(default_factory=lambda: DetectorConfig(quad_decimate=1.0))
    #: a motion may take its expected time plus this (s)
    motion_margin_s: float = 10.0
    #: no frame for this long (s) while looking is a fault
    camera_timeout_s: float = 2.0


class HandEyeCalibration(PoseVisits):
    """The machine of the module docstring. ``views``: one ``calib.handeye.HandEyeView`` per
    visited view; ``skipped``: (view name, reason); ``failure``: why no view was planned
    (empty when it was); ``tag_xyz_mm``: the tag's centre as located at the start (seed's
    hand-eye; arm frame, mm)."""

    # the tables: armsm/tables.py (HANDEYE)
    NAME: ClassVar[str] = HANDEYE.NAME
    INITIAL: ClassVar[str] = HANDEYE.INITIAL
    STATES: ClassVar[list] = HANDEYE.STATES
    TRANSITIONS: ClassVar[list] = HANDEYE.TRANSITIONS
    RECOVERY_STATE: ClassVar[str] = "stopped"

    def __init__(self, arm: Arm, config: HandEyeConfig, *, clock: Clock | None = None,
                 log: EventLog | None = None, kin: DofbotKinematics | None = None,
                 on_view: Callable[[HandEyeView, int, int], Any] | None = None,
                 on_skip: Callable[[PlannedView, str], Any] | None = None) -> None:
        self.config = config
        super().__init__(clock or arm.clock, log, motion_margin_s=config.motion_margin_s,
                         camera_timeout_s=config.camera_timeout_s)
        if config.frames_per_view < 1:
            raise ValueError("frames_per_view must be at least 1")
        if not config.settle_s >= 0:
            raise ValueError("settle_s must be >= 0")
        if not config.tag_size_mm > 0:
            raise ValueError("tag_size_mm must be > 0")
        self.arm = arm
        self.kin = kin or getattr(arm, "kin", None)
        if not isinstance(self.kin, DofbotKinematics):
            raise ValueError("hand-eye calibration needs a DOFBOT (a wrist camera on its Arm4); "
                             f"this arm's kinematics are {type(self.kin).__name__}")
        self.on_view, self.on_skip = on_view, on_skip
        self.planned: list[PlannedView] = list(config.views or [])
        self.views: list[HandEyeView] = []
        self.skipped: list[tuple[str, str]] = []
        self.failure = ""
        self.tag_id: int | None = config.tag_id
        self.tag_xyz_mm: tuple[float, float, float] | None = None
        self.image_size: tuple[int, int] | None = None
        self.detector = TagDetector(config.detector)
        self._todo: list[PlannedView] = []
        self._current: PlannedView | None = None
        self._start: tuple[float, ...] = ()
        self._corners: list[np.ndarray] = []
        self._tries = 0

    # -- the summary the run loop reports ---------------------------------------------------
    def summary(self) -> dict:
        return {"views": len(self.planned), "visited": len(self.views),
                "seen": sum(v.corners is not None for v in self.views),
                "skipped": [{"name": n, "reason": r} for n, r in self.skipped],
                "failure": self.failure or None}

    def _skip(self, view: PlannedView, why: str) -> None:
        self.skipped.append((view.name, why))
        self.decide("skip", f"{view}: {why}", skip={"name": view.name, "reason": why})
        if self.on_skip is not None:
            self.on_skip(view, why)

    def _tag_corners(self, frame: Any) -> np.ndarray | None:
        """The calibration tag's corners (4 x 2 px) in ``frame``, or None; the first frame with
        exactly one tag fixes ``tag_id`` when none was given."""
        self.image_size = (int(frame.image.shape[1]), int(frame.image.shape[0]))
        dets = self.detector.detect(frame.image)
        if self.tag_id is None:
            if len(dets) != 1:
                return None
            self.tag_id = int(dets[0].id)
        for d in dets:
            if int(d.id) == self.tag_id:
                return np.asarray(d.corners, float)
        return None

    # -- states ---------------------------------------------------------------------------------
    def step_idle(self) -> None:
        self._start = tuple(float(v) for v in self.arm.joints())
        self.fire("start", f"at ({', '.join(f'{v:.1f}' for v in self._start)})")

    def enter_locating(self) -> None:
        self._tries = 0
        self.restart_camera_timeout()

    def step_locating(self) -> None:
        if self.now - self.entered_at < self.config.settle_s:
            return
        frame = self.frame_or_timeout("finding the calibration tag")
        if frame is None:
            return
        corners = self._tag_corners(frame)
        self._tries += 1
        if corners is None:
            if self._tries >= self.config.locate_frames:
                which = f"tag {self.config.tag_id}" if self.config.tag_id is not None else \
                    "one calibration tag (exactly one)"
                self.failure = f"{which} is not in view at the start posture"
                self.fire("not_found", self.failure)
            return
        self.tag_xyz_mm = self._locate(corners)
        if not self.planned:
            self.planned = plan_views(self.tag_xyz_mm, self.config.hand_eye, self.config.camera,
                                      tag_size_mm=self.config.tag_size_mm,
                                      count=self.config.count, kin=self.kin, start=self._start,
                                      gripper=self._start[5] if len(self._start) > 5 else 30.0)
        if not self.planned:
            at = ", ".join(f"{v:.0f}" for v in self.tag_xyz_mm)
            self.failure = (f"no reachable view of the tag at ({at}) mm: put it 220-300 mm "
                            "in front of the base")
            self.fire("not_found", self.failure)
            return
        self._todo = list(self.planned)
        x, y, z = self.tag_xyz_mm
        self.fire("located", f"tag {self.tag_id} near ({x:.0f}, {y:.0f}, {z:.0f}) mm; "
                             f"{len(self.planned)} views")

    def _locate(self, corners: np.ndarray) -> tuple[float, float, float]:
        """The tag's centre in the arm frame (mm) from its corners, the joints now and the
        planning hand-eye transform."""
        import cv2

        cam = self.config.camera
        k = np.asarray(cam.camera_matrix, float)
        ideal = cam.undistort_points(corners, new_matrix=k)
        obj = tag_object_points(self.config.tag_size_mm)
        _, _, tv = cv2.solvePnP(obj.reshape(-1, 1, 3), ideal.reshape(-1, 1, 2), k, np.zeros(5),
                                flags=cv2.SOLVEPNP_IPPE)
        pose = self.kin.camera_matrix(self.arm.joints(), self.config.hand_eye)
        p = pose[:3, :3] @ np.asarray(tv, float).reshape(3) + pose[:3, 3]
        return float(p[0]), float(p[1]), float(p[2])

    def enter_moving(self) -> None:
        while self._todo:
            view = self._todo.pop(0)
            try:
                motion = self.arm.move_joints(view.joints)
            except UnreachableError as exc:
                self._skip(view, str(exc))
                continue
            self._current = view
            self.begin_motion(motion)
            return
        self.fire("finished", f"{len(self.views)} views visited, {len(self.skipped)} skipped")

    def enter_capturing(self) -> None:
        self._corners = []
        self._tries = 0
        self.restart_camera_timeout()

    def step_capturing(self) -> None:
        frame = self.frame_or_timeout("capturing a hand-eye view")
        if frame is None:
            return
        corners = self._tag_corners(frame)
        self._tries += 1
        if corners is not None:
            self._corners.append(corners)
        if self._tries < self.config.frames_per_view:
            return
        seen = np.mean(self._corners, axis=0) if self._corners else None
        view = HandEyeView(self._current.name, tuple(float(v) for v in self.arm.joints()), seen)
        self.views.append(view)
        if self.on_view is not None:
            self.on_view(view, len(self.views), len(self.views) + len(self._todo))
        self.fire("captured", self._current.name)

    def enter_returning(self) -> None:
        try:
            self.begin_motion(self.arm.move_joints(self._start))
        except UnreachableError as exc:
            self.decide("stay", f"not returning to the start: {exc}")
            self.fire("returned", "stayed")

    def step_returning(self) -> None:
        if self.motion_finished():
            self.fire("returned", "back at the start")

    def enter_done(self) -> None:
        self.cycles += 1


def run_hand_eye(arm: Arm, camera: Any, config: HandEyeConfig, *,
                 on_view: Callable[[HandEyeView, int, int], Any] | None = None,
                 on_skip: Callable[[PlannedView, str], Any] | None = None,
                 log: EventLog | None = None, max_time: float | None = None,
                 fps: float = 30.0) -> tuple[HandEyeCalibration, Any]:
    """Visit the views with ``arm`` and ``camera`` (``hal.camera.Camera``) under the run loop;
    returns the machine (``views``, ``skipped``, ``failure``) and the run's
    ``armsm.run.RunResult`` (``ok``; ``reason`` ``interrupted`` after Ctrl-C, the arm halted)."""
    from armsm.run import run

    machine = HandEyeCalibration(arm, config, log=log, on_view=on_view, on_skip=on_skip)
    limit = max_time if max_time is not None else 120.0 + 30.0 * max(config.count,
                                                                      len(machine.planned))
    result = run(machine, camera, until="cycle", max_time=limit, fps=fps)
    return machine, result


def describe(view: HandEyeView) -> str:
    """One progress line's description of a visited view."""
    j = ", ".join(f"{v:.1f}" for v in view.joints[:5])
    return f"{view.name} at ({j}): " + ("tag seen" if view.corners is not None else
                                        "tag NOT seen")


__all__ = ["HandEyeCalibration", "HandEyeConfig", "describe", "run_hand_eye"]
