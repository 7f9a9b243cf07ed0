"""The closed-loop simulator: a simulated arm and a rendered camera that share one world.

``SimWorld`` holds a scene (``vision.render.Scene``: tags and bricks on a table), a fixed
overhead camera, one ``ManualClock`` and a ``SimArm``. The arm is the fake Magician (kinematics,
joint limits, speed-limited motions on the clock) whose gripper really carries a brick: closing
it with the tool over a brick's top picks the brick up, the brick then follows the tool (and
turns with r), and opening it puts the brick down on the table where it is. The camera renders
the world as it is at each frame and advances the shared clock by one frame period, so a loop of
``frame = camera.read(); machine.step(frame)`` runs the whole system faster than real time.

The arm itself is not drawn (an overhead camera would see it; perception here happens while it
is out of the way). Two things hide the truth the way a real cell does, for calibrating the camera
with the arm (``armsm calibrate arm``): an **end-effector tag** (scene key ``effector_tag: {id,
size_mm, offset_mm: [dx, dy, dz], yaw_deg}``, a tag printed on a card held face up by the gripper
or on the suction cup), drawn at the arm's physical tool pose — its centre at the tool point plus
the offset in the end effector's frame (x along the tool direction r, y 90° to its left, z up),
its yaw ``r + yaw_deg``, at its own height — and **arm repeatability** (scene key
``arm_repeatability_mm``, default 0; the Magician's spec is 0.2): every motion ends at a point
drawn uniformly in a ball of that radius around its target, while ``pose()`` keeps reporting the
commanded pose (the forward kinematics of the joint targets), as a real arm's does. The physical
tool pose (``SimArm.tool_pose``) also decides what the gripper takes and where a carried brick
is; ``SimWorld.detach_effector_tag()`` takes the card off.

URIs: ``hal.open_arm("sim://SCENE.yaml")`` creates the world of that scene file (or returns its
arm); ``hal.open_camera("sim://SCENE.yaml")`` then returns that world's
camera (without an arm opened first it is the plain scene renderer of ``hal.simcam``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from hal.arm import Motion
from hal.camera import Camera
from hal.clock import ManualClock
from hal.errors import UriError
from hal.fake import FakeArm
from hal.uri import DeviceUri

GRIP_XY_MM = 8.0  #: the tool must be this close (horizontally) to a brick's centre to take it
GRIP_Z_MM = 12.0  #: and at most this far below the brick's top (and not above it)


@dataclass(frozen=True)
class EffectorTag:
    """A tag fixed face up to the end effector: tag36h11 ``id``, black-square edge ``size_mm``,
    its centre's offset from the tool point in the end effector's frame (``offset_mm``: x along
    the tool direction r, y 90 degrees to its left, z up; mm) and its yaw relative to r
    (``yaw_deg``, degrees, counter-clockwise seen from above)."""

    id: int
    size_mm: float = 30.0
    offset_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0

    def pose_at(self, x: float, y: float, z: float, r: float) -> tuple[float, float, float,
                                                                     float]:
        """(x, y, z, yaw) of the tag's centre (arm frame, mm, deg) for a tool at (x, y, z) with
        rotation r (mm, deg)."""
        dx, dy, dz = self.offset_mm
        c, s = math.cos(math.radians(r)), math.sin(math.radians(r))
        return x + c * dx - s * dy, y + s * dx + c * dy, z + dz, r + self.yaw_deg


def effector_tag_from_dict(doc: object) -> EffectorTag:
    """``{id, size_mm?, offset_mm?: [dx, dy, dz], yaw_deg?}`` (mm, deg) as an ``EffectorTag``;
    ``ValueError`` naming what is wrong."""
    if not isinstance(doc, dict) or "id" not in doc:
        raise ValueError("effector_tag must be a mapping with an 'id'")
    unknown = set(doc) - {"id", "size_mm", "offset_mm", "yaw_deg"}
    if unknown:
        raise ValueError(f"effector_tag: unknown key(s) {', '.join(sorted(unknown))} "
                         "(allowed: id, offset_mm, size_mm, yaw_deg)")
    off = doc.get("offset_mm", (0.0, 0.0, 0.0))
    if not isinstance(off, Sequence) or len(off) != 3:
        raise ValueError("effector_tag.offset_mm must be [dx, dy, dz] (mm)")
    tag = EffectorTag(int(doc["id"]), float(doc.get("size_mm", 30.0)),
                      tuple(float(v) for v in off), float(doc.get("yaw_deg", 0.0)))
    if not (tag.size_mm > 0 and all(map(math.isfinite, (*tag.offset_mm, tag.yaw_deg,
                                                        tag.size_mm)))):
        raise ValueError("effector_tag: size_mm must be > 0 and every value finite")
    return tag


class SimArm(FakeArm):
    """The fake Magician with a gripper that carries bricks of ``world``'s scene."""

    world: SimWorld | None = None
    held: int | None = None
    _hold: tuple[float, float, float] = (0.0, 0.0, 0.0)  # brick - tool (x, y) and yaw - r

    model = "sim-magician"

    def _tool_after_queue(self) -> tuple[float, ...]:
        """The physical tool pose once the queue has run: the planned joints' forward
        kinematics plus the last queued motion's repeatability error."""
        x, y, z, r = self.kin.forward(self._planned())
        ex, ey, ez = self._error_of(self._index)
        return x + ex, y + ey, z + ez, r

    def __post_init__(self) -> None:
        super().__post_init__()
        #: each motion's repeatability error (mm, arm frame), by queue index
        self._errors: dict[int, tuple[float, float, float]] = {}

    # -- repeatability (hidden from pose()) ---------------------------------------------------
    def _error_of(self, index: int) -> tuple[float, float, float]:
        return self._errors.get(index, (0.0, 0.0, 0.0))

    def _enqueue(self, kind, joints, target, duration):
        m = super()._enqueue(kind, joints, target, duration)
        w = self.world
        if w is not None and w.repeatability_mm > 0 and kind in ("move", "joints", "home"):
            v = w.arm_rng.normal(size=3)  # a uniform point in the ball of that radius
            scale = w.repeatability_mm * w.arm_rng.random() ** (1.0 / 3.0) / math.hypot(*v)
            self._errors[m.index] = (float(v[0] * scale), float(v[1] * scale),
                                     float(v[2] * scale))
        else:  # a gripper or suction command: the arm stays where it is
            self._errors[m.index] = self._error_of(m.index - 1)
        return m

    def tool_pose(self) -> tuple[float, float, float, float]:
        """Where the tool physically is now (x, y, z mm, r deg): the forward kinematics of the
        joints (interpolated during a motion), plus the repeatability error, which grows from the
        previous motion's to this motion's as it runs. Nothing is recorded in ``commands``:
        this is the simulator's truth, not an arm query."""
        return self.tool_pose_of(self.tool_state())

    def tool_state(self) -> tuple:
        """What ``tool_pose`` needs, taken now and kept as plain values (a few µs: no
        kinematics), for ``tool_pose_of`` to turn into the pose later: the camera takes it on
        every frame, and the pose is worked out only for the frames that are looked at."""
        self._advance()
        if self._queue and self._queue[0].start is not None and not self._alarms:
            job = self._queue[0]
            now = self.clock.now()
            f = 1.0 if job.duration <= 0 else min(1.0, max(0.0, (now - job.start) / job.duration))
            moving = job.duration > 0  # ``_interp``: a motion of no duration stays at its start
            return (job.start_joints, job.end_joints if moving else None, f,
                    self._error_of(job.motion.index - 1), self._error_of(job.motion.index))
        err = self._error_of(self._done_index)
        return self._joints, None, 0.0, err, err

    def tool_pose_of(self, state: tuple) -> tuple[float, float, float, float]:
        """The tool pose (x, y, z mm, r deg) of a ``tool_state``."""
        j0, j1, f, e0, e1 = state
        joints = j0 if j1 is None else tuple(a + (b - a) * f for a, b in zip(j0, j1))
        err = e0 if e0 is e1 else tuple(a + (b - a) * f for a, b in zip(e0, e1))
        x, y, z, r = self.kin.forward(joints)
        return x + err[0], y + err[1], z + err[2], r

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
        return _carry(self._hold, x, y, r)

    def held_pose(self) -> tuple[float, float, float] | None:
        """(x, y, yaw) of the held brick now (where the physical tool carries it), or None."""
        if self.held is None:
            return None
        x, y, _, r = self.tool_pose()
        return self._carried(x, y, r)


def _carry(hold: tuple[float, float, float], x: float, y: float, r: float
           ) -> tuple[float, float, float]:
    """``SimArm._carried`` for a grip offset ``hold`` (brick - tool: x, y mm in the tool's
    frame, yaw deg)."""
    ux, uy, dyaw = hold
    c, s = math.cos(math.radians(r)), math.sin(math.radians(r))
    return x + c * ux - s * uy, y + s * ux + c * uy, r + dyaw


class SimWorld:
    """A scene, an overhead camera and an arm on one clock; see the module docstring."""

    def __init__(self, scene, camera, effects=None, *, fps: float = 30.0, seed: int = 0,
                 arm_uri: str = "fake://", supersample: int = 1,
                 effector_tag: EffectorTag | None = None,
                 arm_repeatability_mm: float = 0.0) -> None:
        import numpy as np

        import hal

        if not (math.isfinite(arm_repeatability_mm) and arm_repeatability_mm >= 0):
            raise ValueError(f"arm_repeatability_mm must be a finite number >= 0, "
                             f"got {arm_repeatability_mm!r}")
        self.scene, self.camera_model, self.effects = scene, camera, effects
        self.fps, self.supersample = fps, supersample
        #: the tag on the end effector (None: none, or taken off with ``detach_effector_tag``)
        self.effector_tag = effector_tag
        #: radius (mm) of the ball around its target that each motion ends in
        self.repeatability_mm = float(arm_repeatability_mm)
        #: the repeatability errors' own random stream (the image noise's is ``rng``)
        self.arm_rng = np.random.default_rng([seed, 1])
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

    def detach_effector_tag(self) -> None:
        """Take the card with the end-effector tag off the arm (a person does, after
        calibrating): it is no longer drawn."""
        self.effector_tag = None

    def effector_tag_now(self):
        """The end-effector tag where the physical tool holds it now, as a
        ``vision.render.Tag`` at its own height, or None without one."""
        if self.effector_tag is None:
            return None
        from vision.render import Tag

        g = self.effector_tag
        x, y, z, yaw = g.pose_at(*self.arm.tool_pose())
        return Tag(g.id, x, y, yaw, g.size_mm, z_mm=z)

    def scene_now(self):
        """The scene as the camera sees it now: the held brick under the gripper (drawn standing
        on the table there: the renderer has no bricks in the air) and the end-effector tag."""
        return self.scene_of(self.snapshot())

    def snapshot(self) -> tuple:
        """What the camera sees now, as plain values taken in a few µs (the scene, the held
        brick's index and grip, the effector tag, the arm's ``tool_state``); ``scene_of`` makes
        the scene from it when a frame is looked at."""
        arm, card = self.arm, self.effector_tag
        if arm.held is None and card is None:
            return self.scene, None, None, None, None
        return self.scene, arm.held, arm._hold, card, arm.tool_state()

    def scene_of(self, snapshot: tuple):
        """The scene of a ``snapshot`` (see ``scene_now``)."""
        scene, held, hold, card, state = snapshot
        if held is None and card is None:
            return scene
        tool = self.arm.tool_pose_of(state)
        if held is not None:
            bricks = list(scene.bricks)
            x, y, yaw = _carry(hold, tool[0], tool[1], tool[3])
            bricks[held] = replace(bricks[held], x_mm=x, y_mm=y, yaw_deg=yaw)
            scene = replace(scene, bricks=bricks)
        if card is not None:
            from vision.render import Tag

            x, y, z, yaw = card.pose_at(*tool)
            scene = replace(scene, tags=[*scene.tags, Tag(card.id, x, y, yaw, card.size_mm,
                                                           z_mm=z)])
        return scene


class WorldFrame:
    """A ``CameraFrame`` look-alike whose image and truth are made only when first used (the
    machines look at frames only while they perceive)."""

    def __init__(self, world: SimWorld, snapshot: tuple, timestamp: float, index: int) -> None:
        self._world, self._snapshot, self._made = world, snapshot, None
        self.timestamp, self.index, self.depth = timestamp, index, None
        self._image = self._truth = None

    @property
    def scene(self):
        """The scene this frame shows (``SimWorld.scene_of`` its snapshot), made on first use."""
        if self._made is None:
            self._made = self._world.scene_of(self._snapshot)
        return self._made

    @property
    def truth(self) -> dict:
        """The frame's exact ground truth (``vision.render.truth_for``), made on first use."""
        if self._truth is None:
            from vision.render import truth_for

            self._truth = truth_for(self.scene, self._world.camera_model)
        return self._truth

    @property
    def image(self):
        if self._image is None:
            from vision.render import render

            w = self._world
            self._image = render(self.scene, w.camera_model, w.effects,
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
        frame = WorldFrame(w, w.snapshot(), w.clock.now(), self.index)
        self.index += 1
        return frame


_WORLDS: dict[str, SimWorld] = {}


def world_from_file(path: str | Path, **overrides) -> SimWorld:
    """A world from a scene file (see ``hal.simcam``); the camera there is the overhead one.
    Two more keys are the world's: ``effector_tag`` (``effector_tag_from_dict``) and
    ``arm_repeatability_mm`` (see the module docstring)."""
    from hal.simcam import load_scene_file
    from vision.render import camera_from_dict, effects_from_dict, scene_from_dict

    doc = load_scene_file(path)
    name = f"scene file {str(path)!r}"
    try:
        opts = {"fps": _scene_number(doc, "fps", 30.0, 1e-3, 1e3),
                "seed": int(_scene_number(doc, "seed", 0, 0, 2**32 - 1, integer=True)),
                "arm_repeatability_mm": _scene_number(doc, "arm_repeatability_mm", 0.0, 0.0)}
        if doc.get("effector_tag") is not None:
            opts["effector_tag"] = effector_tag_from_dict(doc["effector_tag"])
        if not isinstance(doc.get("camera"), dict):
            raise ValueError("no 'camera' section (fx, fy, cx, cy, width, height, pose)")
        for key in ("tags", "bricks"):
            if not isinstance(doc.get(key) or [], list) or not all(
                    isinstance(t, dict) for t in doc.get(key) or []):
                raise ValueError(f"'{key}' must be a list of mappings")
        if doc.get("frames") is not None:
            _scene_number(doc, "frames", 0, 0, 10 ** 9, integer=True)
        scene = scene_from_dict(doc)
        _finite_fields(scene, "scene")
        for what, items in (("tags", scene.tags), ("bricks", scene.bricks)):
            for i, item in enumerate(items):
                _finite_fields(item, f"{what}[{i}]")
                if getattr(item, "size_mm", 1) is not None and not getattr(item, "size_mm",
                                                                            1) > 0:
                    raise ValueError(f"{what}[{i}].size_mm must be > 0")
        camera = camera_from_dict(doc["camera"])
        _finite_fields(camera, "camera")
        if not (camera.width > 0 and camera.height > 0 and camera.fx > 0 and camera.fy > 0):
            raise ValueError("camera: width, height, fx and fy must be > 0")
        effects = effects_from_dict(doc.get("effects"))
        _finite_fields(effects, "effects")
    except (KeyError, TypeError, ValueError, AttributeError, IndexError, OverflowError) as exc:
        what = f"missing {exc}" if isinstance(exc, KeyError) else str(exc)
        raise UriError(f"{name}: {what}") from None
    opts.update(overrides)
    return SimWorld(scene, camera, effects, **opts)


def _scene_number(doc: dict, key: str, default: float, lo: float, hi: float = math.inf, *,
                  integer: bool = False) -> float:
    """The scene file's number ``key`` (default ``default``), finite and in [lo, hi]."""
    v = doc.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int if integer else (int, float)) \
            or not lo <= v <= hi or not math.isfinite(v):
        raise ValueError(f"{key} must be {'an integer' if integer else 'a number'} in "
                         f"[{lo:g}, {hi:g}], not {v!r}")
    return float(v)


def _finite_fields(item: object, what: str) -> None:
    """``ValueError`` naming the field when a number of a scene item is not a finite number."""
    import dataclasses

    import numpy as np

    for f in dataclasses.fields(item):
        v = getattr(item, f.name)
        numeric = str(f.type).startswith(("int", "float", "tuple[float", "tuple[int"))
        none_ok = "None" in str(f.type)
        for x in v if isinstance(v, tuple) else (v,):
            if numeric and (isinstance(x, bool) or not isinstance(
                    x, (int, float, np.integer, np.floating)) and not (x is None and none_ok)):
                raise ValueError(f"{what}.{f.name} must be a number, not {x!r}")
            bad = (isinstance(x, np.ndarray) and x.dtype.kind == "f"
                   and not np.all(np.isfinite(x))) or (
                isinstance(x, (int, float, np.floating)) and not isinstance(x, bool)
                and not abs(x) < 1e15)
            if bad:
                raise ValueError(f"{what}.{f.name} must be finite")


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
