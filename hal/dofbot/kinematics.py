"""DOFBOT Pro kinematics from the URDF chain (DOFBOT_Pro-V24): FK, camera pose, 5-DOF IK.

Frame and units (``shared/reference/frames.md``): the **DOFBOT arm frame** is the URDF base frame,
origin on the base plate under joint 1, **+y the arm's front**, +z up, so +x is the arm's right.
The x-forward frame used elsewhere in the project (x forward, y left, z up) is::

    x_fwd = y_dofbot        y_left = -x_dofbot        z = z          (``to_x_forward``)

Public lengths are millimetres and public angles degrees; the URDF is in metres and radians and is
converted here, at the ``hal/`` boundary. Joint values in the public API are **servo angles** as
the vendor's Arm_Lib uses them (servos 1-4 in 0..180, servo 5 in 0..270, 90 = the URDF zero);
the URDF joint angles are ``q_i = servo_i - 90``.

The chain is composed KDL-style, one segment per URDF joint (``T = Trans(xyz) RPY(rpy)
Rot(axis, q)``), not as DH parameters; the gripping point is the fixed frame (0, 0.09, 0) on Arm5.
Joint 5's axis is taken as -y (one copy of the URDF says +y; it only changes the sign of the roll
and never the gripping point, which lies on that axis).

Tool orientation in this module:

* ``yaw``   base yaw q1 in degrees (0 = the arm faces +y, counter-clockwise seen from above);
* ``pitch`` angle of the gripper's approach axis below the horizontal, in the arm's vertical plane,
  degrees in (-180, 180]: 90 = straight down, 0 = horizontal towards the arm's front (the +y
  axis of joint 1's frame, where servo 1 turns the arm), -90 = straight up (all servos at 90),
  +-180 = horizontal towards the back (an arm leaning back over its base). The vendor's IK
  "Roll" (KDL RPY roll of the tool frame) is ``-pitch``;
* ``roll``  wrist roll q5 = servo 5 - 90 in degrees (servo 5 at 90 -> roll 0).

IK: base yaw analytically (the 0.6 mm lateral offset of the links included), then the planar
3-link problem in the arm's plane analytically for a given pitch (both elbow signs, and leaning
forward or backward over the base). With no requested pitch, the pitch closest to straight down
that reaches is found on a 1 deg grid and refined by bisection to 1e-3 deg. Every solution is
checked against the servo limits and by FK; the residual is reported, and a solution whose
residual exceeds ``tol_mm`` is refused, never returned.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hal.errors import UnreachableError

# ----------------------------------------------------------------------------- the URDF chain
# DOFBOT_Pro-V24 URDF (shared/reference/dofbot.md), metres and radians, exactly as published.


@dataclass(frozen=True)
class UrdfJoint:
    """One URDF joint: origin (m), origin rpy (rad), axis, limits (rad)."""

    name: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    axis: tuple[float, float, float]
    limit: tuple[float, float]


CHAIN: tuple[UrdfJoint, ...] = (
    UrdfJoint("Arm1", (0.0, 0.0, 0.0895), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0),
              (-math.pi / 2, math.pi / 2)),
    UrdfJoint("Arm2", (0.0, 0.0, 0.0330), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0),
              (-math.pi / 2, math.pi / 2)),
    UrdfJoint("Arm3", (-0.00055, 0.0, 0.08285), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0),
              (-math.pi / 2, math.pi / 2)),
    UrdfJoint("Arm4", (-0.00005, 0.0, 0.08285), (math.pi / 2, 0.0, 0.0), (1.0, 0.0, 0.0),
              (-math.pi / 2, math.pi / 2)),
    UrdfJoint("Arm5", (0.0, 0.078149, 0.00215), (0.0, 0.0, 0.0), (0.0, -1.0, 0.0),
              (-math.pi / 2, math.pi)),
)
GRIP_POINT_M = (0.0, 0.09, 0.0)  #: gripping point, fixed on Arm5
CAMERA_XYZ_M = (-0.0002, 0.0689, 0.0506)  #: camera joint origin, fixed on Arm4
CAMERA_RPY = (0.0087, 0.0, 0.0)

#: The seed's hand-eye transform (Dofbot_Track's EndToCamMat): camera optical frame (OpenCV:
#: x right, y down, z along the optical axis) in the gripping-point frame, R = Rx(-90 deg),
#: t = (0, -90, 50) mm. Other vendor nodes use t = (0, -99, 49) mm, which matches the URDF camera
#: joint (see ``URDF_HAND_EYE_T_MM``).
SEED_HAND_EYE_T_MM = (0.0, -90.0, 50.0)
URDF_HAND_EYE_T_MM = (0.0, -99.0, 49.0)

_EPS_DEG = 1e-7  #: limit round-off allowance
_PITCH_GRID_DEG = 1.0  #: grid of the pitch search (deg), refined by bisection to ...
_PITCH_TOL_DEG = 1e-3  #: ... this (deg)


def _rot(axis: Sequence[float], angle: float) -> np.ndarray:
    x, y, z = axis
    c, s = math.cos(angle), math.sin(angle)
    C = 1.0 - c
    return np.array([
        [c + x * x * C, x * y * C - z * s, x * z * C + y * s],
        [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
        [z * x * C - y * s, z * y * C + x * s, c + z * z * C],
    ])


def _rpy(r: float, p: float, y: float) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: Rz(y) Ry(p) Rx(r)."""
    return _rot((0, 0, 1), y) @ _rot((0, 1, 0), p) @ _rot((1, 0, 0), r)


def _transform(rotation: np.ndarray, xyz: Sequence[float]) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = xyz
    return t


_CAMERA = _transform(_rpy(*CAMERA_RPY), CAMERA_XYZ_M)

# Planar constants derived from the chain (asserted so that an edit of the table cannot silently
# break the analytic IK): joints 2-4 turn about x, their origins lie in the y-z plane up to a
# constant x offset, and the tool vector is fixed in Arm4's frame (it lies on joint 5's axis).
assert all(CHAIN[i].axis == (1.0, 0.0, 0.0) for i in (1, 2, 3))
assert CHAIN[2].xyz[1] == 0.0 and CHAIN[3].xyz[1] == 0.0 and CHAIN[4].axis[0] == 0.0
_SHOULDER_Z = CHAIN[0].xyz[2] + CHAIN[1].xyz[2]  # Arm2 height above the base frame (m)
_LATERAL = CHAIN[1].xyz[0] + CHAIN[2].xyz[0] + CHAIN[3].xyz[0] + CHAIN[4].xyz[0]  # along x (m)
_L1 = CHAIN[2].xyz[2]  # shoulder -> elbow
_L2 = CHAIN[3].xyz[2]  # elbow -> wrist (Arm4)
_TOOL_Y = CHAIN[4].xyz[1] + GRIP_POINT_M[1]  # wrist -> grip point in Arm4's frame (after rpy)
_TOOL_Z = CHAIN[4].xyz[2] + GRIP_POINT_M[2]
_L3 = math.hypot(_TOOL_Y, _TOOL_Z)
_DELTA = math.atan2(_TOOL_Z, _TOOL_Y)
_RPY4 = CHAIN[3].rpy[0]  # Arm4's fixed roll (pi/2)
_MAX_REACH_M = _L1 + _L2 + _L3  # shoulder -> grip point, fully stretched
_GRID_A3 = np.radians(np.arange(-180.0, 180.0, _PITCH_GRID_DEG))  # approach angles scanned
_GRID_COS = np.cos(_GRID_A3 + _DELTA)
_GRID_SIN = np.sin(_GRID_A3 + _DELTA)
_ELBOWS = np.array([-1.0, 1.0]).reshape(2, 1, 1)
_GRID_DIST_DOWN = np.abs(np.mod(_GRID_A3 + math.pi / 2 + math.pi, 2 * math.pi) - math.pi)


# ----------------------------------------------------------------------------- frame helpers


def to_x_forward(x: float, y: float, z: float) -> tuple[float, float, float]:
    """DOFBOT arm frame (+y front) -> x-forward frame (x forward, y left, z up); any unit."""
    return y, -x, z


def from_x_forward(x: float, y: float, z: float) -> tuple[float, float, float]:
    """x-forward frame (x forward, y left, z up) -> DOFBOT arm frame (+y front); any unit."""
    return -y, x, z


def rx_deg(angle_deg: float) -> np.ndarray:
    """3x3 rotation about x by ``angle_deg`` degrees."""
    return _rot((1, 0, 0), math.radians(angle_deg))


def hand_eye_matrix(rx_deg_: float = -90.0,
                    t_mm: Sequence[float] = SEED_HAND_EYE_T_MM) -> np.ndarray:
    """4x4 camera-optical-in-gripping-point transform (mm): R = Rx(``rx_deg_``), t = ``t_mm``."""
    return _transform(rx_deg(rx_deg_), [float(v) for v in t_mm])


def rpy_of(matrix: np.ndarray) -> tuple[float, float, float]:
    """KDL ``Rotation::GetRPY`` of a rotation (3x3 or 4x4): (roll, pitch, yaw) in radians."""
    r = np.asarray(matrix)[:3, :3]
    pitch = math.atan2(-r[2, 0], math.hypot(r[0, 0], r[1, 0]))
    if abs(pitch) > math.pi / 2 - 1e-12:  # gimbal lock: KDL's convention
        return math.atan2(-math.copysign(1.0, pitch) * r[0, 1], r[1, 1]), pitch, 0.0
    return math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])


# ----------------------------------------------------------------------------- the chain walk
# Plain floats (no numpy): five small products are several times faster this way.

_Mat = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
_Vec = tuple[float, float, float]


def _as_tuple(m: np.ndarray) -> _Mat:
    return tuple(tuple(float(v) for v in row) for row in m)  # type: ignore[return-value]


def _mul(a: _Mat, b: _Mat) -> _Mat:
    (a0, a1, a2), (a3, a4, a5), (a6, a7, a8) = a
    (b0, b1, b2), (b3, b4, b5), (b6, b7, b8) = b
    return ((a0 * b0 + a1 * b3 + a2 * b6, a0 * b1 + a1 * b4 + a2 * b7, a0 * b2 + a1 * b5 + a2 * b8),
            (a3 * b0 + a4 * b3 + a5 * b6, a3 * b1 + a4 * b4 + a5 * b7, a3 * b2 + a4 * b5 + a5 * b8),
            (a6 * b0 + a7 * b3 + a8 * b6, a6 * b1 + a7 * b4 + a8 * b7, a6 * b2 + a7 * b5 + a8 * b8))


def _apply(r: _Mat, v: Sequence[float]) -> _Vec:
    return (r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
            r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
            r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2])


def _axis_rot(axis: Sequence[float], angle: float) -> _Mat:
    x, y, z = axis
    c, s = math.cos(angle), math.sin(angle)
    k = 1.0 - c
    return ((c + x * x * k, x * y * k - z * s, x * z * k + y * s),
            (y * x * k + z * s, c + y * y * k, y * z * k - x * s),
            (z * x * k - y * s, z * y * k + x * s, c + z * z * k))


_ORIGIN_ROTS = tuple(None if j.rpy == (0.0, 0.0, 0.0) else _as_tuple(_rpy(*j.rpy)) for j in CHAIN)


def _chain(servos: Sequence[float]) -> list[tuple[_Mat, _Vec]]:
    """(rotation, position in m) of Arm1..Arm5 and the gripping point for servos s1..s5 (deg):
    each URDF joint composes Trans(xyz) RPY(rpy) Rot(axis, servo - 90)."""
    r: _Mat = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    p: _Vec = (0.0, 0.0, 0.0)
    out = []
    for joint, origin_rot, angle in zip(CHAIN, _ORIGIN_ROTS, servos):
        d = _apply(r, joint.xyz)
        p = (p[0] + d[0], p[1] + d[1], p[2] + d[2])
        if origin_rot is not None:
            r = _mul(r, origin_rot)
        r = _mul(r, _axis_rot(joint.axis, math.radians(angle - 90.0)))
        out.append((r, p))
    d = _apply(r, GRIP_POINT_M)
    out.append((r, (p[0] + d[0], p[1] + d[1], p[2] + d[2])))
    return out


# The camera's pose in closed form: joint 1 turns about z, joints 2-4 about their frames' x
# (Arm4's fixed roll is about x too) and every origin offset along x is along those axes, so the
# grip-point frame with servo 5 at 90 is Rz(q1) Rx(q2 + q3 + roll4 + q4) and its origin
# Rz(q1) applied to a planar sum. One pass of a few sines instead of five matrix products.
assert CHAIN[0].axis == (0.0, 0.0, 1.0) and CHAIN[0].xyz[:2] == (0.0, 0.0)
assert all(CHAIN[i].rpy == (0.0, 0.0, 0.0) for i in (0, 1, 2))
assert CHAIN[3].rpy[1:] == (0.0, 0.0)
_CAM_BASE_Z = CHAIN[0].xyz[2] + CHAIN[1].xyz[2]
_CAM_X = CHAIN[1].xyz[0] + CHAIN[2].xyz[0] + CHAIN[3].xyz[0]
_CAM_L1 = (CHAIN[2].xyz[1], CHAIN[2].xyz[2])  # in Arm2's frame (y, z)
_CAM_L2 = (CHAIN[3].xyz[1], CHAIN[3].xyz[2])  # in Arm3's frame
_CAM_TOOL = (CHAIN[4].xyz[0] + GRIP_POINT_M[0], CHAIN[4].xyz[1] + GRIP_POINT_M[1],
             CHAIN[4].xyz[2] + GRIP_POINT_M[2])  # grip point in Arm4's frame (servo 5 at 90)
_DEG = math.pi / 180.0


def _grip_pose_s5_90(s1: float, s2: float, s3: float, s4: float) -> tuple[_Mat, _Vec]:
    """(rotation, position in m) of the gripping-point frame with servo 5 at 90 (deg in):
    the same frame as ``_chain(...)[-1]`` for s5 = 90, in closed form."""
    q1 = (s1 - 90.0) * _DEG
    a2 = (s2 - 90.0) * _DEG
    a3 = a2 + (s3 - 90.0) * _DEG
    a4 = a3 + _RPY4 + (s4 - 90.0) * _DEG
    c2, n2 = math.cos(a2), math.sin(a2)
    c3, n3 = math.cos(a3), math.sin(a3)
    c4, n4 = math.cos(a4), math.sin(a4)
    tx, ty, tz = _CAM_TOOL
    # the arm's plane (local x, y, z before the base yaw)
    lx = _CAM_X + tx
    ly = (c2 * _CAM_L1[0] - n2 * _CAM_L1[1] + c3 * _CAM_L2[0] - n3 * _CAM_L2[1]
          + c4 * ty - n4 * tz)
    lz = (_CAM_BASE_Z + n2 * _CAM_L1[0] + c2 * _CAM_L1[1] + n3 * _CAM_L2[0] + c3 * _CAM_L2[1]
          + n4 * ty + c4 * tz)
    c1, n1 = math.cos(q1), math.sin(q1)
    r = ((c1, -n1 * c4, n1 * n4),
         (n1, c1 * c4, -c1 * n4),
         (0.0, n4, c4))
    return r, (c1 * lx - n1 * ly, n1 * lx + c1 * ly, lz)


def camera_pose(servos: Sequence[float], hand_eye) -> tuple[_Mat, _Vec]:
    """(rotation, origin in mm) of the camera's optical frame in the arm frame, plain floats:
    the gripping-point frame at servos s1..s4 (servo 5 at 90) times ``hand_eye`` (4x4, mm; or
    a ``(rotation, translation)`` pair of plain floats). No input checks (``camera_matrix``
    has them)."""
    r, p = _grip_pose_s5_90(servos[0], servos[1], servos[2], servos[3])
    if isinstance(hand_eye, tuple) and len(hand_eye) == 2:
        hr, ht = hand_eye
    else:
        hr, ht = hand_eye_pair(hand_eye)
    d = _apply(r, ht)
    return _mul(r, hr), (p[0] * 1000.0 + d[0], p[1] * 1000.0 + d[1], p[2] * 1000.0 + d[2])


def hand_eye_pair(hand_eye) -> tuple[_Mat, _Vec]:
    """A 4x4 hand-eye transform as a (rotation, translation) pair of plain floats."""
    h = np.asarray(hand_eye, dtype=float)
    return _as_tuple(h[:3, :3]), tuple(float(v) for v in h[:3, 3])  # type: ignore[return-value]

_SEED_HAND_EYE = hand_eye_pair(hand_eye_matrix())


# ----------------------------------------------------------------------------- limits


def _fmt(v: float) -> str:
    s = f"{v:.2f}".rstrip("0")
    return s + "0" if s.endswith(".") else s


@dataclass(frozen=True)
class ServoLimits:
    """Servo angle ranges in degrees (inclusive) that the IK and moves must respect.

    Defaults: the servos' own ranges, which are also the URDF's joint limits (q = servo - 90:
    +-90 deg for joints 1-4, -90..180 deg for joint 5). Narrow them for a table or a tool.
    """

    s1: tuple[float, float] = (0.0, 180.0)
    s2: tuple[float, float] = (0.0, 180.0)
    s3: tuple[float, float] = (0.0, 180.0)
    s4: tuple[float, float] = (0.0, 180.0)
    s5: tuple[float, float] = (0.0, 270.0)

    def __post_init__(self) -> None:
        for i, (lo, hi) in enumerate(self.ranges(), start=1):
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise ValueError(f"servo {i} limits must be finite with min <= max: ({lo}, {hi})")

    def ranges(self) -> tuple[tuple[float, float], ...]:
        return self.s1, self.s2, self.s3, self.s4, self.s5

    def violation(self, servos: Sequence[float]) -> tuple[float, str, str]:
        """(how far outside in deg, message, limit name) of the worst violation; (0, '', '')
        when every servo is inside."""
        worst = (0.0, "", "")
        for i, (v, (lo, hi)) in enumerate(zip(servos, self.ranges()), start=1):
            if v < lo - _EPS_DEG and lo - v > worst[0]:
                worst = (lo - v, f"servo {i} would be {_fmt(v)} deg, below its minimum "
                                 f"{_fmt(lo)} deg", f"servo {i} min {lo:g} deg")
            elif v > hi + _EPS_DEG and v - hi > worst[0]:
                worst = (v - hi, f"servo {i} would be {_fmt(v)} deg, above its maximum "
                                 f"{_fmt(hi)} deg", f"servo {i} max {hi:g} deg")
        return worst

    def check(self, servos: Sequence[float]) -> None:
        """Raise ``UnreachableError`` naming the servo if any of s1..s5 (deg) is outside."""
        amount, msg, limit = self.violation(servos)
        if amount > 0:
            raise UnreachableError(msg, limit=limit)


# ----------------------------------------------------------------------------- results


@dataclass(frozen=True)
class ToolPose:
    """Gripping point (mm, DOFBOT arm frame) and tool orientation (deg, see the module doc)."""

    x: float
    y: float
    z: float
    yaw: float
    pitch: float
    roll: float

    def as_dict(self) -> dict:
        return {"x": self.x, "y": self.y, "z": self.z, "yaw": self.yaw, "pitch": self.pitch,
                "roll": self.roll}


@dataclass(frozen=True)
class IkSolution:
    """An IK answer: servo angles s1..s5 (deg), the pitch it reaches (deg below horizontal), the
    FK residual (mm, distance between FK(servos) and the target), which way the arm leans
    (``"front"``: the gripping point on the arm's front side, ``"back"``: leaning over the base)
    and the elbow sign (sign of q3)."""

    servos: tuple[float, float, float, float, float]
    pitch: float
    residual_mm: float
    lean: str
    elbow: int


def _finite(values: Sequence[float], names: str, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in values)
    except (TypeError, ValueError) as exc:
        raise UnreachableError(f"{what} must be numbers: {exc}", limit="input") from None
    if len(vals) != len(names.split()):
        raise UnreachableError(f"{what} must have {len(names.split())} values ({names}), "
                               f"got {len(vals)}", limit="input")
    for name, v in zip(names.split(), vals):
        if not math.isfinite(v):
            raise UnreachableError(f"{what}: {name} is {v}, not a finite number", limit="finite")
    return vals


def _servo5(servos: Sequence[float]) -> tuple[float, ...]:
    """s1..s5 from 5 or 6 servo angles (servo 6, the gripper, plays no part)."""
    vals = list(servos)
    if len(vals) == 6:
        vals = vals[:5]
    return _finite(vals, "s1 s2 s3 s4 s5", "servo angles")


def _wrap(a: float) -> float:
    """Angle in radians wrapped to (-pi, pi]."""
    a = math.fmod(a + math.pi, 2 * math.pi)
    if a <= 0:
        a += 2 * math.pi
    return a - math.pi


# ----------------------------------------------------------------------------- the model


@dataclass(frozen=True)
class DofbotKinematics:
    """FK and IK of the DOFBOT Pro (see the module docstring for frames, units and policy).

    ``limits``: servo ranges the IK respects; ``tol_mm``: largest FK residual an IK answer may
    have (the analytic solution is exact to ~1e-10 mm, so anything larger is a bug and refused).
    """

    limits: ServoLimits = ServoLimits()
    tol_mm: float = 0.01

    # -- forward ----------------------------------------------------------------------------
    def frames(self, servos: Sequence[float]) -> list[np.ndarray]:
        """4x4 frames (metres) of Arm1..Arm5 and the gripping point in the base frame."""
        out = []
        for r, p in _chain(_servo5(servos)):
            t = np.eye(4)
            t[:3, :3] = r
            t[:3, 3] = p
            out.append(t)
        return out

    def tool_matrix(self, servos: Sequence[float]) -> np.ndarray:
        """4x4 pose of the gripping-point frame in the DOFBOT arm frame, translation in mm."""
        t = self.frames(servos)[-1].copy()
        t[:3, 3] *= 1000.0
        return t

    def forward(self, servos: Sequence[float]) -> ToolPose:
        """Gripping point (mm) and yaw/pitch/roll (deg) for servos s1..s5 (or s1..s6), degrees.
        Limits are not checked."""
        s = _servo5(servos)
        r, p = _chain(s)[-1]
        approach = (r[0][1], r[1][1], r[2][1])  # the gripper points along its frame's +y
        yaw = math.radians(s[0] - 90.0)
        radial = -math.sin(yaw) * approach[0] + math.cos(yaw) * approach[1]
        pitch = math.degrees(math.atan2(-approach[2], radial))
        return ToolPose(p[0] * 1000.0, p[1] * 1000.0, p[2] * 1000.0, s[0] - 90.0, pitch,
                        s[4] - 90.0)

    def vendor_rpy(self, servos: Sequence[float]) -> tuple[float, float, float]:
        """KDL RPY (roll, pitch, yaw; radians) of the tool frame, as the vendor's FK reports."""
        return rpy_of(self.frames(servos)[-1])

    def camera_link_matrix(self, servos: Sequence[float]) -> np.ndarray:
        """4x4 pose of the URDF camera joint frame (on Arm4) in the arm frame, translation mm.
        This is the URDF link frame, not the OpenCV optical frame (see ``camera_matrix``)."""
        t = self.frames(servos)[3] @ _CAMERA
        t = t.copy()
        t[:3, 3] *= 1000.0
        return t

    def camera_matrix(self, servos: Sequence[float],
                      hand_eye: np.ndarray | None = None) -> np.ndarray:
        """4x4 pose of the camera's OpenCV optical frame in the arm frame (mm).

        ``hand_eye``: optical frame in the gripping-point frame (mm), default the seed's
        ``hand_eye_matrix()`` (Rx(-90 deg), t = (0, -90, 50) mm). The camera is fixed to Arm4,
        so servo 5 (the wrist roll) does not move it: the gripping-point frame is taken with
        servo 5 at 90, as the vendor does while tracking.
        """
        s = _servo5(servos)
        he = _SEED_HAND_EYE if hand_eye is None else hand_eye_pair(hand_eye)
        r, o = camera_pose(s, he)
        return np.array([[*r[0], o[0]], [*r[1], o[1]], [*r[2], o[2]], [0.0, 0.0, 0.0, 1.0]])

    # -- inverse ----------------------------------------------------------------------------
    def inverse(self, x: float, y: float, z: float, roll: float = 0.0, *,
                pitch: float | None = None,
                near: Sequence[float] | None = None) -> IkSolution:
        """Servo angles s1..s5 (deg) putting the gripping point at (x, y, z) mm, DOFBOT frame.

        ``pitch`` (deg below horizontal): reach with exactly this pitch; ``None``: the pitch
        closest to straight down (90) that reaches. ``roll`` (deg): wrist roll, servo 5 =
        roll + 90. ``near`` (servo angles s1..s5): among equally good solutions prefer the one
        closest to it (default all 90). Raises ``UnreachableError`` whose ``limit`` is
        ``"reach"`` (too far, or on the base axis), ``"servo N min/max ..."`` (a joint limit),
        ``"pitch"`` (the requested pitch cannot be reached), ``"finite"``/``"input"``, or
        ``"residual"`` (FK does not confirm the answer; never expected).
        """
        x, y, z, roll = _finite((x, y, z, roll), "x y z roll", "target")
        if pitch is not None:
            (pitch,) = _finite((pitch,), "pitch", "pitch")
        s5 = roll + 90.0
        lo5, hi5 = self.limits.s5
        if not lo5 - _EPS_DEG <= s5 <= hi5 + _EPS_DEG:
            raise UnreachableError(
                f"roll {_fmt(roll)} deg needs servo 5 = {_fmt(s5)} deg, outside its range "
                f"{_fmt(lo5)}..{_fmt(hi5)} deg (roll {_fmt(lo5 - 90)}..{_fmt(hi5 - 90)})",
                limit=f"servo 5 {'min' if s5 < lo5 else 'max'} {lo5 if s5 < lo5 else hi5:g} deg")
        where = f"target ({_fmt(x)}, {_fmt(y)}, {_fmt(z)}) mm"
        ref = tuple(near)[:4] if near is not None else (90.0, 90.0, 90.0, 90.0)
        planes = self._planes(x / 1000.0, y / 1000.0, z / 1000.0, where)
        if pitch is not None:
            best = self._best_at(planes, math.radians(-pitch), ref)
            if best is None:
                self._refuse_pitch(planes, math.radians(-pitch), pitch, where)
        else:
            best = self._closest_to_down(planes, ref, where)
        return self._confirm(best[0], s5, (x, y, z), best[1], best[2], where)

    def reachable(self, x: float, y: float, z: float, roll: float = 0.0, *,
                  pitch: float | None = None) -> bool:
        """True when ``inverse`` succeeds for this target (mm, deg)."""
        try:
            self.inverse(x, y, z, roll, pitch=pitch)
        except UnreachableError:
            return False
        return True

    # -- IK internals (metres, radians) ------------------------------------------------------
    def _qlim(self) -> tuple[tuple[float, float], ...]:
        """Joint limits q1..q4 in radians (with the round-off allowance)."""
        eps = math.radians(_EPS_DEG)
        return tuple((math.radians(lo - 90.0) - eps, math.radians(hi - 90.0) + eps)
                     for lo, hi in self.limits.ranges()[:4])

    def _planes(self, x: float, y: float, z: float, where: str
                ) -> list[tuple[float, float, str, float]]:
        """Base-yaw branches: (q1, signed distance rho in the arm plane, lean, height h above
        the shoulder) with q1 inside servo 1's limits. The links sit ``_LATERAL`` m off the arm
        plane along x."""
        horiz2 = x * x + y * y
        d = _LATERAL
        if horiz2 <= d * d + 1e-18:
            raise UnreachableError(
                f"{where} is on the base axis (within {_fmt(abs(d) * 1000)} mm of it): "
                "the base yaw is undefined", limit="reach")
        rho = math.sqrt(horiz2 - d * d)
        h = z - _SHOULDER_Z
        (lo, hi), = self._qlim()[:1]
        out, yaws = [], []
        for r, lean in ((rho, "front"), (-rho, "back")):
            q1 = _wrap(math.atan2(y, x) - math.atan2(r, d))
            yaws.append(q1)
            if lo <= q1 <= hi:
                out.append((q1, r, lean, h))
        if not out:
            q1 = min(yaws, key=lambda a: max(lo - a, a - hi))
            s1 = math.degrees(q1) + 90.0
            lo1, hi1 = self.limits.s1
            side, bound = ("min", lo1) if s1 < lo1 else ("max", hi1)
            raise UnreachableError(
                f"{where} needs servo 1 (base yaw) = {_fmt(s1)} deg, outside its range "
                f"{_fmt(lo1)}..{_fmt(hi1)} deg", limit=f"servo 1 {side} {bound:g} deg")
        return out

    @staticmethod
    def _planar(rho: float, h: float, a3: float, elbow: int
                ) -> tuple[float, float, float] | None:
        """(q2, q3, q4) in radians placing the grip point at (rho, h) from the shoulder with
        approach angle ``a3`` (rad, from the arm plane's +y, counter-clockwise about +x), or
        None when the wrist point is out of reach. Limits are not checked."""
        wy = rho - _L3 * math.cos(a3 + _DELTA)
        wz = h - _L3 * math.sin(a3 + _DELTA)
        c3 = (wy * wy + wz * wz - _L1 * _L1 - _L2 * _L2) / (2.0 * _L1 * _L2)
        if c3 > 1.0 + 1e-12 or c3 < -1.0 - 1e-12:
            return None
        q3 = elbow * math.acos(max(-1.0, min(1.0, c3)))
        phi1 = math.atan2(wz, wy) - math.atan2(_L2 * math.sin(q3), _L1 + _L2 * math.cos(q3))
        q2 = _wrap(phi1 - math.pi / 2)
        q4 = _wrap(a3 - _RPY4 - q2 - q3)
        return q2, q3, q4

    def _solve(self, plane, a3: float, elbow: int, qlim) -> tuple[float, ...] | None:
        """q1..q4 (rad) for one branch and elbow at approach ``a3``, or None (reach, limits)."""
        q1, rho, _, h = plane
        sol = self._planar(rho, h, a3, elbow)
        if sol is None:
            return None
        for q, (lo, hi) in zip(sol, qlim[1:]):
            if not lo <= q <= hi:
                return None
        return (q1, *sol)

    def _best_at(self, planes, a3: float, ref: Sequence[float]):
        """The solution at approach ``a3`` closest to ``ref`` (servo degrees): (q1..q4, lean,
        elbow), or None."""
        qlim = self._qlim()
        best, best_cost = None, math.inf
        for plane in planes:
            for elbow in (-1, 1):
                q = self._solve(plane, a3, elbow, qlim)
                if q is None:
                    continue
                cost = sum((math.degrees(v) + 90.0 - r) ** 2 for v, r in zip(q, ref))
                if cost < best_cost:
                    best, best_cost = (q, plane[2], elbow), cost
        return best

    def _closest_to_down(self, planes, ref: Sequence[float], where: str):
        down = -math.pi / 2
        exact = self._best_at(planes, down, ref)
        if exact is not None:
            return exact
        qlim = self._qlim()
        # All branches and both elbows at once: arrays of shape (elbow, plane, grid).
        rho = np.array([[p[1]] for p in planes])
        h = np.array([[p[3]] for p in planes])
        wy = rho - _L3 * _GRID_COS
        wz = h - _L3 * _GRID_SIN
        c3 = (wy * wy + wz * wz - _L1 * _L1 - _L2 * _L2) / (2.0 * _L1 * _L2)
        q3 = _ELBOWS * np.arccos(np.clip(c3, -1.0, 1.0))
        two_pi = 2 * math.pi
        q2 = np.mod(np.arctan2(wz, wy) - np.arctan2(_L2 * np.sin(q3), _L1 + _L2 * np.cos(q3))
                    + math.pi / 2, two_pi) - math.pi
        q4 = np.mod(_GRID_A3 - _RPY4 - q2 - q3 + math.pi, two_pi) - math.pi
        (lo2, hi2), (lo3, hi3), (lo4, hi4) = qlim[1:]
        ok = ((np.abs(c3) <= 1.0) & (q2 >= lo2) & (q2 <= hi2) & (q3 >= lo3) & (q3 <= hi3)
              & (q4 >= lo4) & (q4 <= hi4))
        dist = np.where(ok, _GRID_DIST_DOWN, np.inf).reshape(2 * len(planes), -1)
        found = []  # (distance from straight down, a3, plane, elbow)
        for k, i in enumerate(np.argmin(dist, axis=1)):
            if math.isfinite(dist[k, i]):
                found.append((float(dist[k, i]), float(_GRID_A3[i]), planes[k % len(planes)],
                              int(_ELBOWS[k // len(planes), 0, 0])))
        if not found:
            self._refuse_any(planes, where)
        dmin = min(f[0] for f in found)
        best = None
        step = math.radians(_PITCH_GRID_DEG)
        tol = math.radians(_PITCH_TOL_DEG)
        for dist, a3, plane, elbow in found:
            if dist > dmin + 1e-9:
                continue
            good, bad = a3, a3 + (step if _wrap(down - a3) > 0 else -step)
            q = self._solve(plane, good, elbow, qlim)
            while abs(bad - good) > tol:  # the feasible edge closest to straight down
                mid = 0.5 * (good + bad)
                qm = self._solve(plane, mid, elbow, qlim)
                if qm is None:
                    bad = mid
                else:
                    good, q = mid, qm
            if q is None:  # cannot happen: the grid sample was feasible
                continue
            cost = (abs(_wrap(good - down)),
                    sum((math.degrees(v) + 90.0 - r) ** 2 for v, r in zip(q, ref)))
            if best is None or cost < best[0]:
                best = (cost, (q, plane[2], elbow))
        if best is None:
            self._refuse_any(planes, where)
        return best[1]

    def _raw_candidates(self, planes, a3: float):
        """Servo angles s1..s4 (deg) of every branch/elbow solving the planar problem at
        ``a3``, limits not checked."""
        for q1, rho, _, h in planes:
            for elbow in (-1, 1):
                sol = self._planar(rho, h, a3, elbow)
                if sol is not None:
                    yield tuple(math.degrees(q) + 90.0 for q in (q1, *sol))

    def _too_far(self, planes, where: str) -> None:
        reach = math.hypot(planes[0][1], planes[0][3])
        if reach > _MAX_REACH_M:
            raise UnreachableError(
                f"{where} is too far: {_fmt(reach * 1000)} mm from the shoulder, the arm "
                f"reaches at most {_fmt(_MAX_REACH_M * 1000)} mm", limit="reach")

    def _refuse_pitch(self, planes, a3: float, pitch: float, where: str) -> None:
        cands = list(self._raw_candidates(planes, a3))
        if not cands:
            self._too_far(planes, where)
            raise UnreachableError(
                f"{where} cannot be reached with pitch {_fmt(pitch)} deg: the wrist would be out "
                f"of reach (upper arm + forearm {_fmt((_L1 + _L2) * 1000)} mm)", limit="pitch")
        _, msg, limit = min((self.limits.violation(c) for c in cands), key=lambda v: v[0])
        raise UnreachableError(f"{where} with pitch {_fmt(pitch)} deg: {msg}", limit=limit)

    def _refuse_any(self, planes, where: str) -> None:
        self._too_far(planes, where)
        worst = None
        for deg in range(-180, 180, 2):
            for c in self._raw_candidates(planes, math.radians(deg)):
                v = self.limits.violation(c)
                if worst is None or v[0] < worst[0]:
                    worst = v
        if worst is None:
            raise UnreachableError(f"{where} is out of reach at every wrist pitch",
                                   limit="reach")
        raise UnreachableError(f"{where} is within reach but no wrist pitch respects the "
                               f"joint limits; the closest: {worst[1]}", limit=worst[2])

    def _confirm(self, q, s5: float, target, lean: str, elbow: int, where: str) -> IkSolution:
        servos = (*self._clamp(tuple(math.degrees(v) + 90.0 for v in q)), s5)
        fk = self.forward(servos)
        residual = math.dist((fk.x, fk.y, fk.z), target)
        if not residual <= self.tol_mm:
            raise UnreachableError(
                f"{where}: the IK answer misses by {residual:.4f} mm (tolerance "
                f"{self.tol_mm} mm); refused", limit="residual")
        return IkSolution(tuple(float(v) for v in servos), fk.pitch, residual, lean, elbow)

    def _clamp(self, servos: Sequence[float]) -> tuple[float, ...]:
        """Pull values within round-off of a limit onto it."""
        return tuple(min(max(v, lo), hi) for v, (lo, hi) in zip(servos, self.limits.ranges()))
