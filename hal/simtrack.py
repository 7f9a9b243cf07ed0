"""The closed-loop simulator for track-and-grasp: the fake DOFBOT with a depth camera on its
wrist, and a tag block on the table that can move and stop.

``TrackWorld`` holds one ``ManualClock``, a ``hal.dofbot.fake.FakeDofbot`` and a block (a
``vision.render.Brick`` with a ``Tag`` on its top face). Each ``camera.read()`` advances the clock
by one frame period (with a frame latency: to the next frame's delivery, see below), places the
renderer's camera where FK of the arm's servos at the exposure and the hand-eye transform put it,
and returns a frame whose colour and depth images are rendered when first used. Closing the gripper
with the gripping point within ``GRIP_XY_MM`` of the block's centre (and below its top) picks it
up; the block then follows the gripping point and is put down where the gripper opens (on the
table).

Frames: the arm works in the DOFBOT frame (+y front, mm); the renderer's world is the project's
x-forward frame (``hal.dofbot.kinematics.to_x_forward``). Block positions given to and reported
by this module (``block_xy``, ``block_motion``) are in the **DOFBOT frame**, mm.

Without rendering (benchmarks, many-run tests): ``ProjectedCamera`` + ``ProjectedVision``
project the tag's corners through the same camera pose instead.

Frame latency (``latency_s``, default 0): as on a real arm, a frame reaches the program after
it was exposed. Frames are exposed every period and delivered ``latency_s`` later; a frame's
``timestamp`` is its exposure time and its picture is of the world and the arm then, while the
arm's read-back at the delivery (``arm.joints()``) is where the servos are by then.

Motion of the block: ``move_block(vx, vy, until=None)`` (mm/s, DOFBOT frame) moves it from now on
(until the given clock time, then it rests).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from hal.camera import Camera
from hal.clock import ManualClock
from hal.dofbot.fake import FakeDofbot
from hal.dofbot.kinematics import DofbotKinematics, hand_eye_matrix, to_x_forward
from hal.dofbot.preset import DOFBOT_PRO_TRACK

GRIP_XY_MM = 10.0
#: the simulator's recognition posture (DOFBOT servo angles, deg): looking about 65 deg down at
#: the table, ~240 mm in front of the base; the arm starts there (``armsm.track.sim_config``
#: makes it the track machine's follow posture)
SIM_FOLLOW = (90.0, 75.0, 20.0, 20.0, 90.0, 30.0)
_TO_FWD = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # DOFBOT -> x-forward


@dataclass
class Block:
    """The tag block: centre (x, y) mm in the DOFBOT frame, edge and height mm, tag id and
    tag size (black square, mm), yaw deg (in the x-forward frame, as the renderer's)."""

    x: float = 0.0
    y: float = 240.0
    size_mm: float = 40.0
    tag_id: int = 0
    tag_mm: float = 25.0
    yaw_deg: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    until: float | None = None


class TrackWorld:
    """A tag block on a table, the fake DOFBOT and its wrist camera on one clock."""

    def __init__(self, block: Block | None = None, *, fps: float = 30.0,
                 start: tuple[float, ...] | None = None, preset=DOFBOT_PRO_TRACK,
                 kin: DofbotKinematics | None = None, effects=None, seed: int = 0,
                 speed_dps: float = 90.0, table_z_mm: float = 0.0,
                 latency_s: float = 0.0, hand_eye: np.ndarray | None = None,
                 repeat_sigma_deg: float = 0.0) -> None:
        from vision.render import PinholeCamera

        if not latency_s >= 0:
            raise ValueError(f"latency_s must be >= 0, got {latency_s!r}")
        self.fps = fps
        self.latency_s = float(latency_s)
        self._next_exposure: float | None = None
        self._exposed: list = []  # (exposure time, capture) not yet delivered
        self.clock = ManualClock()
        self.block = block or Block()
        self.table_z_mm = table_z_mm
        c = preset.camera
        self.camera_model = PinholeCamera(c.fx, c.fy, c.cx, c.cy, c.width, c.height)
        #: the true hand-eye transform the camera renders with (4 x 4, mm; default the
        #: preset's): a calibration world hides one that differs from the seed's numbers
        self.hand_eye = hand_eye_matrix(preset.hand_eye.rx_deg, preset.hand_eye.t_mm) \
            if hand_eye is None else np.array(hand_eye, dtype=float)
        if not repeat_sigma_deg >= 0:
            raise ValueError(f"repeat_sigma_deg must be >= 0, got {repeat_sigma_deg!r}")
        #: repeatability: each ``move_joints`` lands off by this much (deg, Gaussian per servo
        #: 1-4, hidden: the read-back reports the commanded angles)
        self.repeat_sigma_deg = float(repeat_sigma_deg)
        self._landing = np.zeros(6)
        self.arm = FakeDofbot(clock=self.clock, kin=kin or DofbotKinematics(),
                              start=tuple(start or SIM_FOLLOW), speed_dps=speed_dps)
        self.effects = effects
        self.rng = np.random.default_rng(seed)
        self.held = False
        self._t_block = self.clock.now()
        self._hook_gripper()
        if self.repeat_sigma_deg > 0:
            self._hook_moves()
        self.camera = TrackCamera(self)

    # -- the block ----------------------------------------------------------------------------
    def move_block(self, vx: float, vy: float, until: float | None = None) -> None:
        """Move the block at (vx, vy) mm/s (DOFBOT frame) from now until clock time ``until``."""
        self._update_block()
        self.block.vx, self.block.vy, self.block.until = float(vx), float(vy), until

    def _update_block(self) -> None:
        now = self.clock.now()
        b = self.block
        if self.held:
            p = self.arm.kin.forward(self.arm.angles())
            b.x, b.y = p.x, p.y
        else:
            end = now if b.until is None else min(now, max(b.until, self._t_block))
            dt = end - self._t_block
            if dt > 0:
                b.x += b.vx * dt
                b.y += b.vy * dt
            if b.until is not None and now >= b.until:
                b.vx = b.vy = 0.0
                b.until = None
        self._t_block = now

    def block_xy(self) -> tuple[float, float]:
        """The block's centre now (mm, DOFBOT frame)."""
        self._update_block()
        return self.block.x, self.block.y

    def _hook_gripper(self) -> None:
        arm, world = self.arm, self
        plain = arm.gripper_angle

        def gripper_angle(angle: float, *, kind: str = "grip"):
            motion = plain(angle, kind=kind)
            world._update_block()
            tool = arm.kin.forward(arm.planned())
            b = world.block
            top = world.table_z_mm + b.size_mm
            if angle >= 110 and not world.held:
                if math.hypot(tool.x - b.x, tool.y - b.y) <= GRIP_XY_MM and tool.z <= top:
                    world.held = True
                    b.vx = b.vy = 0.0
            elif angle < 110 and world.held:
                world.held = False
                b.x, b.y = tool.x, tool.y
            return motion

        arm.gripper_angle = gripper_angle  # type: ignore[method-assign]

    def _hook_moves(self) -> None:
        arm, world = self.arm, self
        plain = arm.move_joints

        def move_joints(joints):
            motion = plain(joints)
            world._landing = np.zeros(6)
            world._landing[:4] = world.rng.normal(0.0, world.repeat_sigma_deg, 4)
            return motion

        arm.move_joints = move_joints  # type: ignore[method-assign]

    # -- frames -------------------------------------------------------------------------------
    def next_frame(self, capture):
        """Advance the clock to the next frame's delivery and return ``(exposure time,
        capture(exposure time))``: frames are exposed every 1 / ``fps`` s and delivered
        ``latency_s`` later; ``capture`` runs at each exposure (the clock then, so the world
        and the arm are as they were when the frame was exposed). The arm keeps moving between
        an exposure and its delivery: read back at the delivery, its joints are newer than
        the frame. With no latency: one period on, exposed and delivered at once."""
        clock, period = self.clock, 1.0 / self.fps
        if self.latency_s == 0 and not self._exposed:
            clock.advance(period)
            return clock.now(), capture(clock.now())
        if self._next_exposure is None:
            self._next_exposure = clock.now() + period
        while not self._exposed or self._next_exposure <= self._exposed[0][0] + self.latency_s:
            clock.advance(max(0.0, self._next_exposure - clock.now()))
            t = clock.now()
            self._exposed.append((t, capture(t)))
            self._next_exposure += period
        t, cap = self._exposed.pop(0)
        clock.advance(max(0.0, t + self.latency_s - clock.now()))
        return t, cap

    # -- rendering ----------------------------------------------------------------------------
    def scene_now(self):
        from vision.render import Brick, Scene, Tag

        self._update_block()
        b = self.block
        fx, fy, _ = to_x_forward(b.x, b.y, 0.0)
        top = self.table_z_mm + b.size_mm
        if self.held:
            return Scene(table_z_mm=self.table_z_mm)  # lifted away: out of the picture
        return Scene(tags=[Tag(b.tag_id, fx, fy, b.yaw_deg, b.tag_mm, z_mm=top)],
                     bricks=[Brick("white", fx, fy, b.yaw_deg, b.size_mm, b.size_mm,
                                   b.size_mm - 0.5)],
                     table_z_mm=self.table_z_mm)

    def tag_points(self) -> np.ndarray:
        """The tag's centre and its four corners now (5 x 3, mm, DOFBOT frame; yaw ignored)."""
        bx, by = self.block_xy()
        b = self.block
        z = self.table_z_mm + b.size_mm
        h = b.tag_mm / 2
        return np.array([[bx, by, z], [bx - h, by - h, z], [bx + h, by - h, z],
                         [bx + h, by + h, z], [bx - h, by + h, z]])

    def true_angles(self) -> tuple[float, ...]:
        """Where the servos really are (deg): the fake arm's angles plus the repeatability error
        drawn at the last ``move_joints`` (a fresh one for every command, servos 1-4)."""
        angles = self.arm.angles()
        if self.repeat_sigma_deg == 0:
            return angles
        return tuple(float(a + e) for a, e in zip(angles, self._landing))

    def camera_pose_now(self) -> np.ndarray:
        """The wrist camera's true pose now (4 x 4, mm, DOFBOT frame)."""
        return self.arm.kin.camera_matrix(self.true_angles(), self.hand_eye)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N x 2, no distortion) and depths (N, mm along the optical axis) of DOFBOT-frame
        points seen from the wrist camera at the arm's servo angles now."""
        cam = self.camera_pose_now()
        pc = (np.asarray(points, float) - cam[:3, 3]) @ cam[:3, :3]
        c = self.camera_model
        uv = np.column_stack([c.fx * pc[:, 0] / pc[:, 2] + c.cx, c.fy * pc[:, 1] / pc[:, 2] + c.cy])
        return uv, pc[:, 2]

    def camera_now(self):
        """The renderer camera at the arm's current servo angles (x-forward world)."""
        m = self.camera_pose_now()
        return self.camera_model.with_pose(_TO_FWD @ m[:3, :3], _TO_FWD @ m[:3, 3])


#: the calibration world's hidden hand-eye transform (``calibration_world``): the seed's
#: (Rx(-90 deg), t = (0, -90, 50) mm) turned by about 2.6 deg and moved by 5.4 mm, as a
#: camera mounted by hand might be
SIM_TRUE_HAND_EYE_RPY_DEG = (-88.2, 1.1, -1.7)  #: rotation about x, y, z (deg, fixed axes)
SIM_TRUE_HAND_EYE_T_MM = (2.0, -93.0, 54.0)


def true_hand_eye(rpy_deg=SIM_TRUE_HAND_EYE_RPY_DEG, t_mm=SIM_TRUE_HAND_EYE_T_MM) -> np.ndarray:
    """A hand-eye transform (4 x 4, mm) from fixed-axis rotations about x, y, z (deg, applied
    in that order: R = Rz Ry Rx) and a translation (mm, gripping-point frame)."""
    ax, ay, az = (math.radians(v) for v in rpy_deg)
    rx = np.array([[1, 0, 0], [0, math.cos(ax), -math.sin(ax)], [0, math.sin(ax), math.cos(ax)]])
    ry = np.array([[math.cos(ay), 0, math.sin(ay)], [0, 1, 0], [-math.sin(ay), 0, math.cos(ay)]])
    rz = np.array([[math.cos(az), -math.sin(az), 0], [math.sin(az), math.cos(az), 0], [0, 0, 1]])
    m = np.eye(4)
    m[:3, :3] = rz @ ry @ rx
    m[:3, 3] = [float(v) for v in t_mm]
    return m


#: the calibration target: a 40 mm tag (id 3) on a 50 mm block, fixed 260 mm in front
CALIB_BLOCK = dict(x=0.0, y=260.0, size_mm=50.0, tag_id=3, tag_mm=40.0, yaw_deg=0.0)


def calibration_world(seed: int = 0, *, hand_eye: np.ndarray | None = None,
                      repeat_sigma_deg: float = 0.03, noise_sigma: float = 3.0,
                      block: Block | None = None, **kw) -> TrackWorld:
    """The hand-eye calibration's simulator: a fixed tag (``CALIB_BLOCK``), a hidden true
    hand-eye (default ``true_hand_eye()``, not the seed's), servo repeatability
    ``repeat_sigma_deg`` (deg per servo, about 0.2 mm at the gripping point) and image noise
    ``noise_sigma`` (grey levels, plus a slight blur): the detector's corners are noisy too."""
    from vision.render import Effects

    return TrackWorld(block or Block(**CALIB_BLOCK), seed=seed,
                      hand_eye=true_hand_eye() if hand_eye is None else hand_eye,
                      repeat_sigma_deg=repeat_sigma_deg,
                      effects=Effects(noise_sigma=noise_sigma, blur_sigma_px=0.5), **kw)


class TrackFrame:
    """A ``CameraFrame`` look-alike whose colour and depth images are rendered when first used."""

    def __init__(self, world: TrackWorld, timestamp: float, index: int) -> None:
        self._world, self._scene, self._camera = world, world.scene_now(), world.camera_now()
        self.timestamp, self.index = timestamp, index
        self._image = self._depth = None
        self.truth = {"block_xy": world.block_xy()}

    def _render(self) -> None:
        from vision.render import render

        w = self._world
        self._image, _, self._depth = render(self._scene, self._camera, w.effects,
                                             supersample=1, rng=w.rng, depth=True)

    @property
    def image(self):
        if self._image is None:
            self._render()
        return self._image

    @property
    def depth(self):
        if self._depth is None:
            self._render()
        return self._depth

    @property
    def size(self) -> tuple[int, int]:
        return self._world.camera_model.width, self._world.camera_model.height


class ProjectedCapture:
    """What ``ProjectedCamera`` saw at an exposure: the tag's centre and corners (``uv``, 5 x 2
    px), their depths (``z``, mm), or ``uv`` None when the block was held (out of view); and
    the block's centre (``block_xy``, mm, DOFBOT frame)."""

    __slots__ = ("uv", "z", "block_xy")

    def __init__(self, uv, z, block_xy) -> None:
        self.uv, self.z, self.block_xy = uv, z, block_xy


class ProjectedFrame:
    """A frame with no images (for ``ProjectedVision``): ``timestamp`` (the exposure's clock
    time), ``index``, and as ``image`` the ``ProjectedCapture`` made at the exposure (None: made
    by ``ProjectedVision`` at its step, from the arm as it is then)."""

    depth = None

    def __init__(self, timestamp: float, index: int, capture: ProjectedCapture | None = None
                 ) -> None:
        self.timestamp, self.index, self.image = timestamp, index, capture
        self.truth = None if capture is None else {"block_xy": capture.block_xy}


class ProjectedCamera(Camera):
    """Like ``TrackCamera`` but renders nothing: each read returns a ``ProjectedFrame`` with the
    tag projected at its exposure; pair it with ``ProjectedVision``."""

    def __init__(self, world: TrackWorld) -> None:
        self.world = world
        self.index = 0

    def read(self) -> ProjectedFrame:
        t, cap = self.world.next_frame(self._capture)
        self.index += 1
        return ProjectedFrame(t, self.index, cap)

    def _capture(self, t: float) -> ProjectedCapture:
        w = self.world
        if w.held:
            return ProjectedCapture(None, None, w.block_xy())
        uv, z = w.project(w.tag_points())
        return ProjectedCapture(uv, z, w.block_xy())


class _ProjectedResult:
    def __init__(self, t, detections, tracks):
        self.timestamp, self.detections, self.tracks = t, tuple(detections), tuple(tracks)


class ProjectedVision:
    """A ``vision.pipeline.VisionStep`` stand-in without rendering or detection: the tag's
    centre and corners (DOFBOT frame) projected through the wrist camera posed by FK of the servo
    angles the fake arm had at the frame's exposure (the ``ProjectedCapture`` given as the
    image; without one: at the step's clock time), Gaussian noise ``sigma_px`` on each
    corner, the detection centre the corners' mean, fed to the real ``TagTracker``
    (``config.tracker``); depth: the tag centre's along the optical axis, rounded to 1 mm.
    About 0.2 ms a frame (rendering + detection: tens of ms). ``seconds``: time spent in
    ``step``."""

    def __init__(self, config, world: TrackWorld, sigma_px: float = 0.15, seed: int = 0):
        self.config, self.world, self.sigma = config, world, float(sigma_px)
        self.rng = np.random.default_rng(seed)
        self.seconds = 0.0
        self.reset()

    def reset(self) -> None:
        from vision.tracks import TagTracker

        self.tracker = TagTracker(self.config.tracker)

    def step(self, image, t, depth=None):
        t0 = time.perf_counter()
        from vision.depth import DepthReading
        from vision.detect import TagDetection
        from vision.pipeline import TrackedTag

        w = self.world
        dets, reading = [], DepthReading(None, False, 15, 0)
        cap = image if isinstance(image, ProjectedCapture) else \
            ProjectedCapture(None, None, None) if w.held else \
            ProjectedCapture(*w.project(w.tag_points()), None)
        if cap.uv is not None:
            uv, z = cap.uv, cap.z
            corners = uv[1:] + self.rng.normal(0.0, self.sigma, (4, 2))
            cm = w.camera_model
            if z.min() > 0 and corners.min() >= 0 and corners[:, 0].max() <= cm.width - 1 and \
                    corners[:, 1].max() <= cm.height - 1:
                c = corners.mean(axis=0)
                d01 = corners[1] - corners[0]
                dets.append(TagDetection(w.block.tag_id, "tag36h11", (float(c[0]), float(c[1])),
                                         tuple((float(a), float(b)) for a, b in corners), 80.0,
                                         0, t, math.degrees(math.atan2(d01[1], d01[0]))))
                reading = DepthReading(float(round(z[0])), True, 1, 9)
        tracks = self.tracker.update(dets, t)
        result = _ProjectedResult(t, dets, [TrackedTag.of(tr, reading) for tr in tracks])
        self.seconds += time.perf_counter() - t0
        return result


class TrackCamera(Camera):
    """Frames of the world from the wrist camera, exposed every period and delivered
    ``world.latency_s`` later (``TrackWorld.next_frame``); the frame's ``timestamp`` is its
    exposure time, and its images show the world then."""

    def __init__(self, world: TrackWorld) -> None:
        self.world = world
        self.index = 0
        self._exposures = 0

    def read(self) -> TrackFrame:
        _, frame = self.world.next_frame(self._capture)
        self.index += 1
        return frame

    def _capture(self, t: float) -> TrackFrame:
        self._exposures += 1
        return TrackFrame(self.world, t, self._exposures - 1)


__all__ = ["CALIB_BLOCK", "Block", "ProjectedCamera", "ProjectedCapture", "ProjectedFrame",
           "ProjectedVision", "TrackCamera",
           "TrackFrame", "TrackWorld", "calibration_world", "true_hand_eye"]
