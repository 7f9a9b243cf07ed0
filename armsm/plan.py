"""Pick-and-place planning: located bricks and drop tags in, a checked list of arm steps out.

Pure: no I/O and no clock. Every Cartesian target of a brick's steps is checked with the arm's
``check_target`` before the plan is accepted, so a brick the arm cannot reach (or whose drop tag
is missing) is skipped with a reason instead of failing half-way. Units: mm and degrees, arm
frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

from hal.errors import UnreachableError


@dataclass(frozen=True)
class PickConfig:
    """How bricks are picked and placed (each field is documented where it is declared).
    Heights are relative to the table plane ``table_z_mm``; positions are in the arm frame."""

    #: brick colour -> id of its drop-off tag (the seed's red -> 3, black -> 2, white -> 1)
    drop_tags: dict[str, int] = field(
        default_factory=lambda: {"red": 3, "black": 2, "white": 1})
    #: z of the table plane in the arm frame (mm; the machine takes it from the calibration)
    table_z_mm: float = -60.0
    #: a brick's height above the table (mm)
    brick_height_mm: float = 15.0
    #: the gripper closes this far below a brick's top (mm)
    grip_depth_mm: float = 8.0
    #: travel height above a brick's top (mm)
    approach_mm: float = 40.0
    #: a brick is released with its bottom this far above the table (mm)
    release_clearance_mm: float = 2.0
    #: the end-effector r (deg) that closes the jaws across a brick whose long side lies along
    #: the arm's x axis
    gripper_yaw_offset_deg: float = 90.0
    #: the arm's mode for moves between bricks and tags (``jump``, ``movj`` or ``movl``)
    travel_mode: str = "jump"
    #: the arm's mode for the moves down to and up from a brick or tag
    descend_mode: str = "movl"
    #: one brick's footprint (length, width mm); None: no size check. A blob whose measured
    #: size differs by more than ``size_tolerance_mm`` on either side is skipped: two bricks
    #: of one colour touching make one blob, and gripping its centre grips neither
    brick_size_mm: tuple[float, float] | None = (30.0, 15.0)
    #: how far a blob's measured length or width may differ from ``brick_size_mm`` (mm; seen
    #: off-axis, side faces add up to ~2.5 mm to a blob)
    size_tolerance_mm: float = 6.0


@dataclass(frozen=True)
class Step:
    """One arm action: ``move`` (target x, y, z, r and mode), ``grip`` or ``release``."""

    kind: str
    target: tuple[float, ...] = ()
    mode: str = "movj"
    brick: int = -1
    note: str = ""

    def as_dict(self) -> dict:
        return {"kind": self.kind, "target": [round(v, 3) for v in self.target],
                "mode": self.mode, "brick": self.brick, "note": self.note}


@dataclass(frozen=True)
class Skip:
    """A brick left where it is, and why."""

    brick: int
    color: str
    x_mm: float
    y_mm: float
    reason: str

    def as_dict(self) -> dict:
        return {"brick": self.brick, "color": self.color, "x_mm": round(self.x_mm, 2),
                "y_mm": round(self.y_mm, 2), "reason": self.reason}


@dataclass
class Plan:
    """The steps for every brick that can be moved, and the bricks skipped with reasons."""

    steps: list[Step] = field(default_factory=list)
    skipped: list[Skip] = field(default_factory=list)
    bricks: int = 0

    def as_dict(self) -> dict:
        return {"steps": [s.as_dict() for s in self.steps],
                "skipped": [s.as_dict() for s in self.skipped], "bricks": self.bricks}


def gripper_r(brick_yaw_deg: float, offset_deg: float, toward_deg: float = 0.0) -> float:
    """End-effector r (deg) closing across a brick whose long side is at ``brick_yaw_deg``.
    A brick is symmetric under 180°, so of the two the one nearest ``toward_deg`` is chosen —
    the arm's radial direction to the brick (on a Magician r = J1 + J4, so this keeps J4
    nearest 0: least wrist rotation)."""
    r = brick_yaw_deg + offset_deg
    return r + 180.0 * round((toward_deg - r) / 180.0)


def _size_mismatch(b: object, c: PickConfig) -> str:
    """Why ``b``'s measured footprint is not one brick's, or ""."""
    length, width = getattr(b, "length_mm", None), getattr(b, "width_mm", None)
    if c.brick_size_mm is None or length is None or width is None:
        return ""
    want_l, want_w = c.brick_size_mm
    if abs(length - want_l) <= c.size_tolerance_mm and abs(width - want_w) <= c.size_tolerance_mm:
        return ""
    return (f"a {length:.0f} x {width:.0f} mm blob is not one {want_l:g} x {want_w:g} mm brick "
            f"(bricks of one colour touching?)")


def plan_pick_and_place(bricks: Sequence, tags: dict[int, object], config: PickConfig,
                        check: Callable[[float, float, float, float], object],
                        check_move: Callable[[Sequence[float], Sequence[float], str], object]
                        | None = None, start: Sequence[float] | None = None) -> Plan:
    """Plan every brick (objects with ``color``, ``x_mm``, ``y_mm``, ``yaw_deg``) onto the drop
    tag of its colour (``tags``: id → object with ``x_mm``, ``y_mm``); ``check(x, y, z, r)``
    raises ``UnreachableError`` for a target the arm cannot reach.

    With ``check_move(from, to, mode)`` (``Arm.check_move``) and the arm's pose ``start``
    (x, y, z, r), every move is checked the way the arm will run it, from where the arm will
    be then — a jump's lifted points included; a brick with a move that fails is skipped. The
    plan's first move comes from wherever the arm is (often high, at home): when a jump from
    there would lift it out of reach, that move (nothing held yet) is a joint move instead.
    """
    if check_move is not None and start is None:
        raise ValueError("check_move needs the arm's start pose")
    pose = tuple(float(v) for v in start) if start is not None else None
    plan = Plan(bricks=len(bricks))
    c = config
    top = c.table_z_mm + c.brick_height_mm
    grip_z = top - c.grip_depth_mm
    place_z = c.table_z_mm + c.release_clearance_mm + c.brick_height_mm - c.grip_depth_mm
    up = top + c.approach_mm
    for i, b in enumerate(bricks):
        color = str(b.color)
        odd = _size_mismatch(b, c)
        if odd:
            plan.skipped.append(Skip(i, color, b.x_mm, b.y_mm, odd))
            continue
        tag_id = c.drop_tags.get(color)
        if tag_id is None:
            plan.skipped.append(Skip(i, color, b.x_mm, b.y_mm,
                                     f"no drop tag is configured for colour {color!r}"))
            continue
        tag = tags.get(tag_id)
        if tag is None:
            plan.skipped.append(Skip(i, color, b.x_mm, b.y_mm,
                                     f"drop tag {tag_id} for {color} is not visible"))
            continue
        bx, by, tx, ty = float(b.x_mm), float(b.y_mm), float(tag.x_mm), float(tag.y_mm)
        r = gripper_r(float(b.yaw_deg), c.gripper_yaw_offset_deg,
                      math.degrees(math.atan2(by, bx)))
        # on the way the wrist may turn by 180 deg (the brick looks the same) to stay nearest
        # the radial direction over the drop tag: least wrist rotation, inside J4's range
        rp = gripper_r(r - c.gripper_yaw_offset_deg, c.gripper_yaw_offset_deg,
                       math.degrees(math.atan2(ty, tx)))
        steps = [
            Step("move", (bx, by, up, r), c.travel_mode, i, "above brick"),
            Step("move", (bx, by, grip_z, r), c.descend_mode, i, "down to brick"),
            Step("grip", brick=i, note="close gripper"),
            Step("move", (bx, by, up, r), c.descend_mode, i, "lift brick"),
            Step("move", (tx, ty, up, rp), c.travel_mode, i, f"above drop tag {tag_id}"),
            Step("move", (tx, ty, place_z, rp), c.descend_mode, i, "down to drop tag"),
            Step("release", brick=i, note="open gripper"),
            Step("move", (tx, ty, up, rp), c.descend_mode, i, "retreat"),
        ]
        try:
            if check_move is None:
                for s in steps:
                    if s.kind == "move":
                        check(*s.target)
            else:  # checks each target too
                steps = _checked_moves(steps, pose, check_move, first=not plan.steps)
                pose = steps[-1].target
        except UnreachableError as exc:
            plan.skipped.append(Skip(i, color, bx, by, f"unreachable: {exc}"))
            continue
        plan.steps.extend(steps)
    return plan


def _checked_moves(steps: list[Step], pose: tuple, check_move: Callable, first: bool
                   ) -> list[Step]:
    """``steps`` with every move checked from the pose before it (``UnreachableError`` if one
    fails); the plan's ``first`` move becomes a joint move when its jump cannot be run."""
    out = []
    for s in steps:
        if s.kind == "move":
            try:
                check_move(pose, s.target, s.mode)
            except UnreachableError:
                if not (first and s.mode == "jump"):
                    raise
                s = Step(s.kind, s.target, "movj", s.brick, s.note + " (joint move)")
                check_move(pose, s.target, s.mode)
            first = False
            pose = s.target
        out.append(s)
    return out


def cluster(points: Iterable, radius_mm: float) -> list[list]:
    """Group observations (objects with ``x_mm``, ``y_mm`` and ``color``/``id``) of the same
    object across frames: same colour (or id) and within ``radius_mm`` of a group's mean."""
    groups: list[list] = []
    for p in points:
        key = getattr(p, "color", None) or getattr(p, "id", None)
        best, best_d = None, radius_mm
        for g in groups:
            gk = getattr(g[0], "color", None) or getattr(g[0], "id", None)
            if gk != key:
                continue
            mx = sum(q.x_mm for q in g) / len(g)
            my = sum(q.y_mm for q in g) / len(g)
            d = math.hypot(p.x_mm - mx, p.y_mm - my)
            if d <= best_d:
                best, best_d = g, d
        if best is None:
            groups.append([p])
        else:
            best.append(p)
    return groups
