"""The closed-loop simulator: a simulated arm and a rendered camera that share one world.

``SimWorld`` holds a scene (``vision.render.Scene``: tags and bricks on a table), a fixed
overhead camera, one ``ManualClock`` and a ``SimArm``. The arm is the fake Magician (kinematics,
joint limits, speed-limited motions on the clock) whose gripper really carries a brick: closing
it with the tool over a brick's top picks the brick up, the brick then follows the tool (and
turns with r), and opening it puts the brick down on the table where it is. The camera renders
the world as it is at each frame and advances the shared clock by one frame period, so a loop of
``frame = camera.read(); machine.step(frame)`` runs the whole system faster than real time.

The arm itself is not drawn (an overhead camera would see it; perception here happens while it
is out of the way). URIs: ``hal.open_arm("sim://SCENE.yaml")`` creates the world of that scene
file (or returns its arm); ``hal.open_camera("sim://SCENE.yaml")`` then returns that world's
camera (without an arm opened first it is the plain scene renderer of ``hal.simcam``).
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

from hal.arm import Motion
from hal.camera import Camera
from hal.clock import ManualClock
from hal.errors import UriError
from hal.fake import FakeArm
from hal.uri import DeviceUri

GRIP_XY_MM = 8.0  #: the tool must be this close (horizontally) to a brick's centre to take it
GRIP_Z_MM = 12.0  #: and at most this far below the brick's top (and not above it)


class SimArm(FakeArm):
    """The fake Magician with a gripper that carries bricks of ``world``'s scene."""

    world: SimWorld | None = None
    held: int | None = None
    _hold: tuple[float, float, float] = (0.0, 0.0, 0.0)  # brick - tool (x, y) and yaw - r

    model = "sim-magician"

    def _tool_after_queue(self) -> tuple[float, ...]:
        return self.kin.forward(self._planned())

    def gripper(self, action: str) -> Motion:
        motion = super().gripper(action)
        w = self.world
        if w is None:
            return motion
        x, y, z, r = self._tool_after_queue()
        if action == "close" and self.held is None:
            for i, b in enumerate(w.scene.bricks):
                top = w.scene.table_z_mm + b.height_mm
                if (math.hypot(b.x_mm - x, b.y_mm - y) <= GRIP_XY_MM
                        and top - GRIP_Z_MM <= z <= top + 1e-6):
                    self.held = i
                    c, s = math.cos(math.radians(r)), math.sin(math.radians(r))
                    dx, dy = b.x_mm - x, b.y_mm - y
                    self._hold = (c * dx + s * dy, -s * dx + c * dy, b.yaw_deg - r)
                    break
        elif action in ("open", "off") and self.held is not None:
            w.move_brick(self.held, *self._carried(x, y, r))
            self.held = None
        return motion

    def _carried(self, x: float, y: float, r: float) -> tuple[float, float, float]:
        """Where the held brick is for a tool at (x, y) with rotation r (mm, deg): the grip
        offset, kept in the tool's frame, turns with the tool."""
        ux, uy, dyaw = self._hold
        c, s = math.cos(math.radians(r)), math.sin(math.radians(r))
        return x + c * ux - s * uy, y + s * ux + c * uy, r + dyaw

    def held_pose(self) -> tuple[float, float, float] | None:
        """(x, y, yaw) of the held brick now, or None."""
        if self.held is None:
            return None
        p = self.pose()
        return self._carried(p.x, p.y, p.r)


class SimWorld:
    """A scene, an overhead camera and an arm on one clock; see the module docstring."""

    def __init__(self, scene, camera, effects=None, *, fps: float = 30.0, seed: int = 0,
                 arm_uri: str = "fake://", supersample: int = 1) -> None:
        import numpy as np

        import hal

        self.scene, self.camera_model, self.effects = scene, camera, effects
        self.fps, self.supersample = fps, supersample
        self.clock = ManualClock()
        fake = hal.open_arm(arm_uri, clock=self.clock)
        self.arm = SimArm(clock=self.clock, kin=fake.kin, joint_speed_dps=fake.joint_speed_dps,
                          linear_speed_mm_s=fake.linear_speed_mm_s, dwell_s=fake.dwell_s)
        self.arm.world = self
        self.rng = np.random.default_rng(seed)
        self.camera = WorldCamera(self)

    def move_brick(self, i: int, x: float, y: float, yaw: float) -> None:
        """Put brick ``i`` down at (x, y) with ``yaw`` (mm, deg) on the table."""
        bricks = list(self.scene.bricks)
        bricks[i] = replace(bricks[i], x_mm=float(x), y_mm=float(y), yaw_deg=float(yaw))
        self.scene = replace(self.scene, bricks=bricks)

    def scene_now(self):
        """The scene as the camera sees it now: the held brick under the gripper (drawn standing
        on the table there: the renderer has no bricks in the air)."""
        held = self.arm.held_pose()
        if held is None:
            return self.scene
        bricks = list(self.scene.bricks)
        x, y, yaw = held
        bricks[self.arm.held] = replace(bricks[self.arm.held], x_mm=x, y_mm=y, yaw_deg=yaw)
        return replace(self.scene, bricks=bricks)


class WorldFrame:
    """A ``CameraFrame`` look-alike whose image is rendered only when first used (the machine
    looks at frames only while it perceives; the truth is cheap and always there)."""

    def __init__(self, world: SimWorld, scene, timestamp: float, index: int) -> None:
        from vision.render import truth_for

        self._world, self._scene = world, scene
        self.timestamp, self.index, self.depth = timestamp, index, None
        self.truth = truth_for(scene, world.camera_model)
        self._image = None

    @property
    def image(self):
        if self._image is None:
            from vision.render import render

            w = self._world
            self._image = render(self._scene, w.camera_model, w.effects,
                                 supersample=w.supersample, rng=w.rng)[0]
        return self._image

    @property
    def size(self) -> tuple[int, int]:
        return self._world.camera_model.width, self._world.camera_model.height


class WorldCamera(Camera):
    """Frames of the world (rendered lazily); each read advances the world clock by one frame
    period."""

    def __init__(self, world: SimWorld) -> None:
        self.world = world
        self.index = 0

    def read(self) -> WorldFrame:
        w = self.world
        w.clock.advance(1.0 / w.fps)
        frame = WorldFrame(w, w.scene_now(), w.clock.now(), self.index)
        self.index += 1
        return frame


_WORLDS: dict[str, SimWorld] = {}


def world_from_file(path: str | Path, **overrides) -> SimWorld:
    """A world from a scene file (see ``hal.simcam``); the camera there is the overhead one."""
    from hal.simcam import load_scene_file
    from vision.render import camera_from_dict, effects_from_dict, scene_from_dict

    doc = load_scene_file(path)
    opts = {"fps": float(doc.get("fps", 30.0)), "seed": int(doc.get("seed", 0))}
    opts.update(overrides)
    return SimWorld(scene_from_dict(doc), camera_from_dict(doc["camera"]),
                    effects_from_dict(doc.get("effects")), **opts)


def open_world(target: str) -> SimWorld:
    """The world of the scene file ``target`` (created on first use, then shared)."""
    key = str(Path(target).resolve())
    if key not in _WORLDS:
        _WORLDS[key] = world_from_file(target)
    return _WORLDS[key]


def existing_world(target: str) -> SimWorld | None:
    return _WORLDS.get(str(Path(target).resolve()))


def forget_worlds() -> None:
    """Drop every registered world (tests)."""
    _WORLDS.clear()


def open_sim_arm(uri: DeviceUri) -> SimArm:
    """``sim://SCENE.yaml`` as an arm URI (the ``hal.uri`` table points here): the arm of that
    scene file's world, created on first use. No options."""
    uri.options_as({})
    if not uri.target:
        raise UriError(f"{uri.raw}: no scene file given (sim://scene.yaml)")
    return open_world(uri.target).arm


def open_sim_camera(uri: DeviceUri) -> Camera:
    """``sim://SCENE.yaml`` as a camera URI: the camera of that scene's world when its arm was
    opened first (and no options are given), else the plain scene renderer of ``hal.simcam``."""
    world = existing_world(uri.target) if uri.target and not uri.options else None
    if world is not None:
        return world.camera
    from hal.simcam import open_sim

    return open_sim(uri)
