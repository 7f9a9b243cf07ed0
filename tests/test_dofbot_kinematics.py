"""DOFBOT kinematics: FK against the reference table, camera pose, IK round trips, pitch policy,
refusals with their reasons, frame mapping; servo angle <-> raw mapping and range refusals."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from hal.dofbot import servos as sv
from hal.dofbot.kinematics import (
    URDF_HAND_EYE_T_MM,
    DofbotKinematics,
    ServoLimits,
    from_x_forward,
    hand_eye_matrix,
    to_x_forward,
)
from hal.errors import NotRespondingError, ProtocolError, UnreachableError

K = DofbotKinematics()

# shared/reference/dofbot.md: servos 1-5 (deg) -> gripping point (m), roll (rad), yaw (rad)
FK_TABLE = [
    ((90, 90, 90, 90, 90), (-0.000600, -0.002150, 0.456349), 1.570796, 0.0),
    ((90, 120, 0, 0, 90), (-0.000600, 0.116262, 0.091129), -1.047198, 0.0),
    ((90, 150, 12, 20, 90), (-0.000600, 0.121823, 0.250737), 0.034907, 0.0),
    ((130, 55, 34, 16, 90), (-0.113561, 0.134404, 0.027058), -1.308997, 0.698132),
    ((45, 60, 30, 40, 90), (0.165043, 0.165892, 0.066823), -0.872665, -0.785398),
]


# ------------------------------------------------------------------------------ forward


@pytest.mark.parametrize(("servos", "xyz_m", "roll", "yaw"), FK_TABLE)
def test_fk_matches_the_reference_table_to_a_tenth_of_a_mm(servos, xyz_m, roll, yaw):
    p = K.forward(servos)
    for got, want in zip((p.x, p.y, p.z), xyz_m):
        assert got == pytest.approx(want * 1000.0, abs=0.1)
    r, pitch, y = K.vendor_rpy(servos)
    assert r == pytest.approx(roll, abs=1e-5)
    assert y == pytest.approx(yaw, abs=1e-5)
    assert pitch == pytest.approx(0.0, abs=1e-9)
    # the project's pitch (deg below horizontal) is minus the vendor's roll; yaw is q1
    assert p.pitch == pytest.approx(-math.degrees(roll), abs=1e-3)
    assert p.yaw == pytest.approx(servos[0] - 90.0)
    # the 4x4 tool matrix agrees with forward(), rotation = Rz(yaw) Rx(roll)
    t = K.tool_matrix(servos)
    assert np.allclose(t[:3, 3], (p.x, p.y, p.z))
    cz, sz, cx, sx = math.cos(yaw), math.sin(yaw), math.cos(roll), math.sin(roll)
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    assert np.allclose(t[:3, :3], rz @ rx, atol=1e-5)


def test_fk_takes_six_servos_and_ignores_the_gripper():
    a = K.forward((45, 60, 30, 40, 90))
    b = K.forward((45, 60, 30, 40, 90, 170))
    assert a == b


def test_wrist_roll_turns_about_the_gripper_axis_and_does_not_move_the_point():
    a, b = K.forward((100, 70, 40, 30, 90)), K.forward((100, 70, 40, 30, 200))
    assert (a.x, a.y, a.z) == pytest.approx((b.x, b.y, b.z), abs=1e-9)
    assert b.roll == pytest.approx(110.0) and a.roll == 0.0
    ta, tb = K.tool_matrix((100, 70, 40, 30, 90)), K.tool_matrix((100, 70, 40, 30, 200))
    assert np.allclose(ta[:3, 1], tb[:3, 1])  # same approach axis
    assert not np.allclose(ta[:3, 0], tb[:3, 0])


def test_fk_refuses_bad_input():
    with pytest.raises(UnreachableError, match="finite"):
        K.forward((90, math.nan, 90, 90, 90))
    with pytest.raises(UnreachableError, match="5 values"):
        K.forward((90, 90, 90))


def test_camera_pose_agrees_with_the_urdf_camera_joint():
    """With the URDF-matching hand-eye translation the optical centre lies on the URDF camera
    joint (to the URDF's rounding); the seed's translation is ~10 mm off along the wrist."""
    he = hand_eye_matrix(-90.0, URDF_HAND_EYE_T_MM)
    for servos in [s for s, *_ in FK_TABLE]:
        link = K.camera_link_matrix(servos)[:3, 3]
        assert np.linalg.norm(K.camera_matrix(servos, he)[:3, 3] - link) < 1.0
        assert np.linalg.norm(K.camera_matrix(servos)[:3, 3] - link) < 12.0


def test_camera_looks_along_the_gripper_and_ignores_the_wrist_roll():
    detect = (90, 120, 0, 0, 90)  # the seed's detect posture: 60 deg below horizontal
    cam = K.camera_matrix(detect)
    assert np.allclose(cam[:3, 2], K.tool_matrix(detect)[:3, 1], atol=1e-9)
    assert cam[2, 2] == pytest.approx(-math.sin(math.radians(60)), abs=1e-9)
    assert np.allclose(K.camera_matrix((90, 120, 0, 0, 200)), cam)


def test_x_forward_mapping():
    assert to_x_forward(10.0, 200.0, 5.0) == (200.0, -10.0, 5.0)  # +y front -> +x forward
    assert from_x_forward(*to_x_forward(1.0, 2.0, 3.0)) == (1.0, 2.0, 3.0)


# ------------------------------------------------------------------------------ inverse


def _angle_to_down(pitch: float) -> float:
    return abs((pitch - 90.0 + 180.0) % 360.0 - 180.0)


def _random_reachable(n: int, seed: int = 7):
    """FK of random servo angles inside the limits, above the table plane z = 0."""
    rng = random.Random(seed)
    out = []
    while len(out) < n:
        s = tuple(rng.uniform(0, 180) for _ in range(4)) + (90.0,)
        p = K.forward(s)
        if p.z >= 0:
            out.append((s, p))
    return out


def test_ik_round_trip_over_a_grid():
    solved = refused = 0
    for x in range(-200, 201, 50):
        for y in range(-100, 301, 50):
            for z in range(0, 351, 50):
                try:
                    sol = K.inverse(x, y, z)
                except UnreachableError as exc:
                    assert exc.limit and str(exc)
                    refused += 1
                    continue
                solved += 1
                p = K.forward(sol.servos)
                assert math.dist((p.x, p.y, p.z), (x, y, z)) < 1.0
                assert sol.residual_mm < 1e-6
                for i, a in enumerate(sol.servos, start=1):
                    lo, hi = sv.angle_range(i)
                    assert lo <= a <= hi
    assert solved > 250 and refused > 100


def test_ik_finds_every_fk_target_and_the_pitch_closest_to_straight_down():
    for servos, p in _random_reachable(300):
        sol = K.inverse(p.x, p.y, p.z)
        q = K.forward(sol.servos)
        assert math.dist((q.x, q.y, q.z), (p.x, p.y, p.z)) < 1e-6
        # the generating posture is one reachable pitch: the answer is at least as close to down
        assert _angle_to_down(sol.pitch) <= _angle_to_down(p.pitch) + 1e-3, (servos, sol)


def test_ik_with_a_requested_pitch_and_roll():
    for _, p in _random_reachable(100, seed=3):
        sol = K.inverse(p.x, p.y, p.z, roll=-30.0, pitch=p.pitch)
        q = K.forward(sol.servos)
        assert math.dist((q.x, q.y, q.z), (p.x, p.y, p.z)) < 1e-6
        assert q.pitch == pytest.approx(p.pitch, abs=1e-6)
        assert sol.servos[4] == pytest.approx(60.0) and q.roll == pytest.approx(-30.0)


def test_ik_reproduces_the_seed_postures():
    for servos in [(90, 120, 0, 0, 90), (90, 150, 12, 20, 90), (130, 55, 34, 16, 90)]:
        p = K.forward(servos)
        sol = K.inverse(p.x, p.y, p.z, pitch=p.pitch, near=servos)
        assert sol.servos == pytest.approx(servos, abs=1e-5)


def test_straight_down_is_used_when_it_reaches():
    p = K.forward((90, 50, 30, 10, 90))  # s2 + s3 + s4 = 90: pointing straight down
    assert p.pitch == pytest.approx(90.0)
    sol = K.inverse(p.x, p.y, p.z)
    assert sol.pitch == pytest.approx(90.0, abs=1e-6) and sol.lean == "front"


@pytest.mark.parametrize(
    ("target", "kwargs", "limit", "text"),
    [
        ((0, 400, 100), {}, "reach", "too far"),
        ((300, 300, 0), {}, "reach", "too far"),
        ((0, 0, 200), {}, "reach", "base axis"),
        ((0, 250, 20), {"pitch": 90.0}, "pitch", "pitch 90"),
        ((0, 150, 10), {"roll": 200.0}, "servo 5 max 270 deg", "roll 200"),
        ((0, 150, 10), {"roll": -91.0}, "servo 5 min 0 deg", "servo 5"),
        ((0, 20, 20), {}, "servo 4 max 180 deg", "no wrist pitch respects the joint limits"),
        ((0, 200, -100), {}, "servo 2 min 0 deg", "servo 2"),
        ((0, 150, math.nan), {}, "finite", "finite"),
    ],
)
def test_ik_refusals_say_why(target, kwargs, limit, text):
    with pytest.raises(UnreachableError) as info:
        K.inverse(*target, **kwargs)
    assert info.value.limit == limit
    assert text in str(info.value)
    assert not K.reachable(*target, **kwargs)


def test_narrowed_limits_are_respected_and_named():
    kin = DofbotKinematics(limits=ServoLimits(s1=(45.0, 135.0), s4=(0.0, 90.0)))
    with pytest.raises(UnreachableError) as info:
        kin.inverse(200.0, 0.0, 50.0)  # straight to the side: base yaw -90 or +90
    assert info.value.limit.startswith("servo 1") and "base yaw" in str(info.value)
    for _, p in _random_reachable(100, seed=11):
        try:
            sol = kin.inverse(p.x, p.y, p.z)
        except UnreachableError:
            continue
        assert 45.0 <= sol.servos[0] <= 135.0 and sol.servos[3] <= 90.0


def test_the_residual_check_refuses_a_wrong_answer(monkeypatch):
    """A planar solution that FK does not confirm is refused, never returned."""
    real = DofbotKinematics._planar

    def off_by_a_bit(rho, h, a3, elbow):
        sol = real(rho, h, a3, elbow)
        return None if sol is None else (sol[0] + 0.01, sol[1], sol[2])

    monkeypatch.setattr(DofbotKinematics, "_planar", staticmethod(off_by_a_bit))
    with pytest.raises(UnreachableError) as info:
        K.inverse(0.0, 150.0, 10.0)
    assert info.value.limit == "residual" and "misses by" in str(info.value)


# ------------------------------------------------------------------------------ servos


@pytest.mark.parametrize(
    ("servo", "angle", "raw"),
    [(1, 90, 2000), (1, 0, 900), (1, 180, 3100), (6, 30, 1266), (2, 120, 1633), (3, 0, 3100),
     (4, 180, 900), (5, 90, 1486), (5, 270, 3700), (5, 0, 380)],
)
def test_angle_to_raw_is_the_vendor_mapping(servo, angle, raw):
    assert sv.angle_to_raw(servo, angle) == raw
    back = sv.raw_to_angle(servo, raw)
    assert back == pytest.approx(angle, abs=sv.resolution_deg(servo))


@pytest.mark.parametrize(
    ("servo", "angle", "limit"),
    [(1, -0.5, "servo 1 min 0 deg"), (2, 180.1, "servo 2 max 180 deg"),
     (5, 270.5, "servo 5 max 270 deg"), (5, -1, "servo 5 min 0 deg"),
     (6, 181, "servo 6 max 180 deg"), (3, math.inf, "servo 3 finite")],
)
def test_range_checked_on_both_sides(servo, angle, limit):
    with pytest.raises(UnreachableError) as info:
        sv.angle_to_raw(servo, angle)
    assert info.value.limit == limit and f"servo {servo}" in str(info.value)


def test_six_angles_all_checked_first():
    with pytest.raises(UnreachableError, match="servo 6 angle -3 deg is below its range 0..180"):
        sv.angles_to_raw((90, 90, 90, 90, 90, -3))
    with pytest.raises(UnreachableError, match="expected 6"):
        sv.angles_to_raw((90, 90))


def test_read_back_zero_means_no_answer():
    assert sv.raw_to_angle(3, 0) is None
    with pytest.raises(NotRespondingError, match="servo 3 did not answer"):
        sv.raw_to_angle_strict(3, 0)
    with pytest.raises(ProtocolError, match="servo 1 read back raw 4000"):
        sv.raw_to_angle(1, 4000)
    with pytest.raises(ValueError, match="servo id"):
        sv.spec(7)
