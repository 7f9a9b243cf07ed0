"""Pick and place (seed 001): a fixed camera over the table, bricks carried to the drop-off tag
of their colour once the semaphore turns green.

    waiting ──green──▶ perceiving ──perceived──▶ planning ──next_move/grip/release──▶ executing
       ▲                  │ red                     │ nothing                      {move, grip,
       │                  ▼                         ▼                               release}
       └──── homed ◀── homing ◀── home ── done ◀───────── finished ──────────────────┘
                                                 paused ◀─pause─ (red while executing: after
                                                   └──resume──▶   the current motion)
    fault (any state): halt; clear alarms and home where safe (``recover``), else stopped.

The machine never blocks: motions are started on entering an executing state and polled once
per ``step(frame)``; every motion has a timeout (expected time + margin). Frames are camera
frames (``hal.camera.CameraFrame``, located with the table calibration by
``armsm.perceive.TablePerception``), ``armsm.perceive.Observation``s already located elsewhere
(a camera process on the bus; then the machine needs no table calibration: ``table=None``), or
None when there is none this step.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

from armsm.core import EventLog, MachineBase
from armsm.perceive import Observation, TablePerception
from armsm.plan import PickConfig, Plan, Step, cluster, plan_pick_and_place
from armsm.tables import PICK
from calib.locate import Located
from calib.table import TableCalibration
from hal.arm import Arm
from hal.clock import Clock
from vision.bricks import BrickConfig, default_config
from vision.detect import DetectorConfig
from vision.pipeline import VisionConfig


@dataclass
class PickMachineConfig:
    """Everything the pick-and-place machine needs besides the arm and the table calibration
    (each field is documented where it is declared)."""

    #: how bricks are picked and placed (drop tags by colour, heights, move modes)
    pick: PickConfig = field(default_factory=PickConfig)
    #: the per-frame vision step. The detector runs at full resolution without blur: with
    #: ``min_white_black_diff`` 10 it is fast on noisy images too, and blur (``quad_sigma`` 0.8,
    #: used here before) loses small tags on real photos (benchmarks/bench_detect_real.py)
    vision: VisionConfig = field(default_factory=lambda: VisionConfig(
        detector=DetectorConfig(quad_decimate=1.0), roi_tracking=False))
    #: the brick colours (HSV ranges) and blob limits
    bricks: BrickConfig = field(default_factory=default_config)
    #: camera frames observed while perceiving before planning
    perceive_frames: int = 5
    #: frames a brick or drop tag must be seen in to count
    min_seen: int = 3
    #: observations of one object across frames lie within this of each other (mm, table)
    cluster_mm: float = 12.0
    #: a motion may take its expected time plus this (s) before it is a fault
    motion_margin_s: float = 10.0
    #: no frame for this long (s) while perceiving is a fault (``math.inf``: wait, saying why;
    #: ``armsm pick --perception bus`` does, as its camera is a process it sees come and go)
    camera_timeout_s: float = 2.0
    #: observations made elsewhere (``Observation.age_s``: a camera process on the bus) older
    #: than this (s) are not planned from; only stale ones for ``camera_timeout_s`` is a fault
    max_observation_age_s: float = 0.5
    #: go home after a plan is carried out (or when there is nothing to do)
    home_when_done: bool = True
    #: per-state timeouts (s) by state name (a parent's covers its children)
    timeouts: dict[str, float] = field(default_factory=lambda: {
        "perceiving": 30.0, "homing": 60.0})

    def waiting_for_cameras(self) -> PickMachineConfig:
        """This configuration for observations from camera processes on a bus: a camera that
        is present but silent or stale is waited for (``perceiving_why`` says so) instead of
        being a fault (no ``camera_timeout_s``, no ``perceiving`` timeout) -- the link pauses
        the machine when the camera itself is gone, and it may be slow under load."""
        return replace(self, camera_timeout_s=math.inf, timeouts={
            k: v for k, v in self.timeouts.items() if k != "perceiving"})

    def perception(self, table: TableCalibration) -> TablePerception:
        """Frames -> observations as this configuration sees them (detector, brick colours,
        brick height) over ``table``: what the machine runs on its own frames, and what a
        camera process working for it runs."""
        return TablePerception(table, self.vision, self.bricks, self.pick.brick_height_mm)


class PickAndPlace(MachineBase):
    """The pick-and-place machine; see the module docstring. Embed it as::

        m = PickAndPlace(arm, table, config, clock=clock)
        m.semaphore("green")
        for frame in camera:
            m.step(frame)
    """

    # the tables: armsm/tables.py (PICK)
    NAME: ClassVar[str] = PICK.NAME
    INITIAL: ClassVar[str] = PICK.INITIAL
    STATES: ClassVar[list] = PICK.STATES
    TRANSITIONS: ClassVar[list] = PICK.TRANSITIONS
    RECOVERY_STATE: ClassVar[str] = "homing"

    def __init__(self, arm: Arm, table: TableCalibration | None,
                 config: PickMachineConfig | None = None, *, clock: Clock | None = None,
                 log: EventLog | None = None) -> None:
        self.config = config or PickMachineConfig()
        super().__init__(clock or arm.clock, log, self.config.timeouts,
                         motion_margin_s=self.config.motion_margin_s,
                         camera_timeout_s=self.config.camera_timeout_s)
        self.arm, self.table = arm, table
        self.pick = self.config.pick
        self.perception: TablePerception | None = None
        if table is not None:
            self._table_z(table.table_z_mm)
            self.perception = self.config.perception(table)
        self.plan: Plan | None = None
        #: the last observation perceived (arm-frame tags and bricks with their pixels), or None
        self.observation: Observation | None = None
        self.light: str | None = None  #: the last semaphore colour given, None before any
        self.index = 0
        self.pause_requested = False
        self.placed: list[int] = []
        self._bricks: list[Located] = []
        self._tags: dict[int, list[Located]] = {}
        self._frames = 0
        self._stale = 0.0

    # -- public control ----------------------------------------------------------------------
    def semaphore(self, color: str) -> None:
        """``green`` starts (or resumes); ``red`` while executing pauses after the current motion
        (and before starting: goes back to waiting)."""
        if color not in ("green", "red"):
            raise ValueError(f"semaphore colour must be 'green' or 'red', not {color!r}")
        self.light = color
        self.now = self.clock.now()
        if color == "green":
            self.pause_requested = False
            if self.state == "paused":
                self._start_step("resume")
            else:
                self.fire("green", "semaphore green")
        else:
            if self.is_in("executing"):
                self.pause_requested = True
                self.decide("pause-requested", "semaphore red: pausing after this motion")
            else:
                self.fire("red", "semaphore red")
        self._run_entries()

    def go(self) -> None:
        """Same as ``semaphore("green")``."""
        self.semaphore("green")

    # -- perceiving ----------------------------------------------------------------------------
    def _table_z(self, z_mm: float) -> None:
        """Plan on the table plane of the calibration that locates the objects."""
        if self.pick.table_z_mm != z_mm:
            self.pick = replace(self.pick, table_z_mm=z_mm)

    def enter_perceiving(self) -> None:
        self._stale = 0.0  # the age (s) of the last stale observation, 0: none since a fresh
        if self.perception is not None:
            self.perception.reset()
        self._bricks, self._tags, self._frames = [], {}, 0
        self.restart_camera_timeout()

    def step_perceiving(self) -> None:
        f = self.frame
        if isinstance(f, Observation) and f.age_s > self.config.max_observation_age_s:
            if not self._stale:
                self.decide("stale", f"observation {f.age_s:.2f} s old (limit "
                                     f"{self.config.max_observation_age_s:g} s): not planned from",
                            age_s=round(f.age_s, 3))
            self._stale = f.age_s
            self.frame = None
        f = self.frame_or_timeout(f"the last observations were stale ({self._stale:.2f} s old)"
                                  if self._stale else "")
        if f is None:
            return
        self._stale = 0.0
        if isinstance(f, Observation):
            obs = f
            self._table_z(obs.table_z_mm)
        elif self.perception is None:
            self.fire("fault", "a camera frame but no table calibration: this machine takes "
                               "located observations (armsm.perceive.Observation) only")
            return
        else:
            obs = self.perception.observe(f)
        self.observation = obs
        for t in obs.tags:
            self._tags.setdefault(t.id, []).append(t)
        self._bricks += obs.bricks
        self._frames += 1
        if self._frames >= self.config.perceive_frames:
            self.fire("perceived", f"{self._frames} frames observed",
                      bricks=len(self._bricks), tags=sorted(self._tags))

    @property
    def perceiving_why(self) -> str:
        """While perceiving, why it does not get on (in words; "" when it does): the
        observations are stale, or none came for longer than ``max_observation_age_s``. The
        words stay the same while the reason lasts (the ages are in the ``stale`` decision)."""
        if self.state != "perceiving":
            return ""
        limit = self.config.max_observation_age_s
        if self._stale:
            return f"perceiving: observations stale (older than {limit:g} s)"
        if self.now - self.last_frame_t > limit:
            return f"perceiving: no observation for over {limit:g} s"
        return ""

    # -- planning ------------------------------------------------------------------------------
    def enter_planning(self) -> None:
        need = self.config.min_seen
        bricks = [_median(g) for g in cluster(self._bricks, self.config.cluster_mm)
                  if len(g) >= need]
        bricks.sort(key=lambda b: (b.x_mm ** 2 + b.y_mm ** 2, b.color))
        tags = {i: _median(obs) for i, obs in self._tags.items() if len(obs) >= need}
        p = self.arm.pose()
        self.plan = plan_pick_and_place(bricks, tags, self.pick, self.arm.check_target,
                                        self.arm.check_move, (p.x, p.y, p.z, p.r))
        self.decide("plan", f"{len(bricks)} bricks, {len(self.plan.steps)} steps, "
                            f"{len(self.plan.skipped)} skipped",
                    bricks=[b.as_dict() for b in bricks], plan=self.plan.as_dict())
        for s in self.plan.skipped:
            self.decide("skip", s.reason, skip=s.as_dict())
        self.index = 0
        self.placed = []
        if not self.plan.steps:
            self.fire("nothing", "no brick can be moved")
        else:
            self._start_step("plan ready")

    # -- executing -----------------------------------------------------------------------------
    @property
    def current(self) -> Step | None:
        if self.plan is None or self.index >= len(self.plan.steps):
            return None
        return self.plan.steps[self.index]

    def _start_step(self, reason: str) -> None:
        s = self.current
        trigger = {"move": "next_move", "grip": "next_grip", "release": "next_release"}[s.kind]
        self.fire(trigger, reason or s.note, step=self.index, **s.as_dict())

    def enter_executing_move(self) -> None:
        s = self.current
        self.begin_motion(self.arm.move_to(*s.target, mode=s.mode))

    def enter_executing_grip(self) -> None:
        self.begin_motion(self.arm.gripper("close"))

    def enter_executing_release(self) -> None:
        self.begin_motion(self.arm.gripper("open"))

    def step_executing(self) -> None:
        if not self.motion_finished(self.current.note):
            return
        s = self.current
        if s.kind == "release":
            self.placed.append(s.brick)
            self.decide("placed", f"brick {s.brick} placed", brick=s.brick)
        self.index += 1
        if self.current is None:
            self.fire("finished", f"{len(self.placed)} bricks placed", placed=self.placed)
        elif self.pause_requested:
            self.fire("pause", "semaphore red", next_step=self.index)
        else:
            self._start_step("")

    # -- the end -------------------------------------------------------------------------------
    def enter_done(self) -> None:
        if self.config.home_when_done:
            self.fire("home", "plan complete")

    def enter_homing(self) -> None:
        self.begin_motion(self.arm.home())

    def step_homing(self) -> None:
        # no motion deadline here: homing has its own state timeout (``timeouts["homing"]``)
        if self.arm.is_done(self.motion):
            self.cycles += 1
            self.fire("homed", "at home")

    def summary(self) -> dict[str, Any]:
        """Bricks placed, skipped with reasons, and the current state."""
        skipped = [s.as_dict() for s in (self.plan.skipped if self.plan else [])]
        return {"state": self.state, "placed": len(self.placed), "skipped": skipped,
                "fault": self.fault_reason}


def _median(obs: list[Located]) -> Located:
    """One object from its observations: median position and yaw (yaw of the first kept for
    wrap-around safety when the spread is large)."""
    first = obs[0]
    yaws = [o.yaw_deg for o in obs]
    yaw = statistics.median(yaws) if max(yaws) - min(yaws) < 90 else first.yaw_deg

    def size(name: str) -> float | None:
        vals = [getattr(o, name) for o in obs if getattr(o, name) is not None]
        return statistics.median(vals) if vals else None

    return Located(first.kind, statistics.median(o.x_mm for o in obs),
                   statistics.median(o.y_mm for o in obs), first.z_mm, yaw,
                   statistics.median(o.u for o in obs), statistics.median(o.v for o in obs),
                   first.id, first.color, size("length_mm"), size("width_mm"))
