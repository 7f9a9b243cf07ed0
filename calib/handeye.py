"""Hand-eye calibration of the DOFBOT's wrist camera (``armsm calibrate hand-eye``): the pure
maths. The arm views one tag fixed on the table from a set of poses (``plan_views``); from the
servo angles read back at each pose and the tag's corners seen there (``HandEyeView``)
``solve_hand_eye`` finds the camera-to-wrist transform X (the camera's optical frame in the
gripping-point frame) and the tag's pose in the arm frame.

Frames and units: the DOFBOT arm frame (+y front, z up, mm; ``hal.dofbot.kinematics``); the
"hand" is the gripping-point frame with servo 5 at 90 (the camera is fixed to Arm4, so the wrist
roll does not move it: ``DofbotKinematics.camera_matrix``); the camera's optical frame is
OpenCV's (x right, y down, z along the view); the tag frame has its corners at
(+-s/2, +-s/2, 0) in the AprilTag order (``vision.tags``). Pixels are raw (distorted) image
pixels, pixel-centre convention; they are undistorted once with the camera model and compared
in the distortion-free image of the same camera matrix. Angles are degrees.

Method: ``cv2.solvePnP`` (IPPE) gives the tag's pose in each view; ``cv2.calibrateHandEye``
(Tsai, Park, Horaud, Daniilidis; the one whose start reprojects best is kept) solves AX = XB;
then ``scipy.optimize.least_squares`` refines X and the tag's pose together on the reprojection
error of every corner in every view. Views whose RMS error exceeds ``max(outlier_px,
outlier_factor x median)`` are left out and the fit redone. Refused (``HandEyeError``, nothing
to write): too few views, rotations about fewer than two distinct axes (AX = XB cannot fix the
translation then; a DOFBOT turning only its base is such a case), or a kept view's RMS error
above ``max_rms_px``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hal.camerainfo import CameraModel
from hal.dofbot.kinematics import DofbotKinematics, camera_pose, hand_eye_pair

#: the hand-eye file's ``kind``
FILE_KIND = "armsm-hand-eye"
FILE_VERSION = 1
#: the largest translation a hand-eye file may hold (mm): the camera is on the wrist
MAX_T_MM = 500.0


class HandEyeError(ValueError):
    """The hand-eye calibration cannot be trusted, or a hand-eye file is invalid (one line)."""


# ----------------------------------------------------------------------------- small helpers


def _rodrigues(rvec: Sequence[float]) -> np.ndarray:
    import cv2

    return cv2.Rodrigues(np.asarray(rvec, float).reshape(3))[0]


def _rvec(r: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.Rodrigues(np.asarray(r, float))[0].reshape(3)


def transform(r: np.ndarray, t: Sequence[float]) -> np.ndarray:
    """4 x 4 transform from a 3 x 3 rotation and a translation (mm)."""
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = np.asarray(t, float).reshape(3)
    return m


def rotation_angle_deg(r: np.ndarray) -> float:
    """The angle (deg) of the rotation ``r`` (3 x 3)."""
    c = (float(np.trace(np.asarray(r)[:3, :3])) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def hand_eye_error(estimate: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """(translation error mm, rotation error deg) between two 4 x 4 hand-eye transforms."""
    e, t = np.asarray(estimate, float), np.asarray(truth, float)
    return (float(np.linalg.norm(e[:3, 3] - t[:3, 3])),
            rotation_angle_deg(e[:3, :3].T @ t[:3, :3]))


def tag_object_points(size_mm: float) -> np.ndarray:
    """The tag's corners (4 x 3, mm) in its own frame, AprilTag order (``vision.tags``)."""
    h = size_mm / 2.0
    return np.array([[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]])


def hand_poses(kin: DofbotKinematics, joints: Sequence[Sequence[float]]) -> list[np.ndarray]:
    """The gripping-point frame (servo 5 at 90; 4 x 4, mm, arm frame) at each joint set."""
    return [kin.camera_matrix(j, np.eye(4)) for j in joints]


# ----------------------------------------------------------------------------- the views


@dataclass(frozen=True)
class PlannedView:
    """A pose to view the tag from: a name and six servo angles (deg; servo 6 the gripper)."""

    name: str
    joints: tuple[float, ...]

    def __str__(self) -> str:
        return f"{self.name} ({', '.join(f'{v:.0f}' for v in self.joints[:5])})"


@dataclass
class HandEyeView:
    """What one pose saw: its name, the servo angles read back there (deg) and the tag's four
    corners (4 x 2 raw px, AprilTag order), or None when the tag was not seen."""

    name: str
    joints: tuple[float, ...]
    corners: np.ndarray | None


def plan_views(tag_xyz_mm: Sequence[float], hand_eye: np.ndarray, camera: CameraModel, *,
               tag_size_mm: float, count: int = 80, kin: DofbotKinematics | None = None,
               start: Sequence[float] | None = None, margin_px: float = 40.0,
               depth_mm: tuple[float, float] = (120.0, 380.0), max_tilt_deg: float = 60.0,
               yaw_span_deg: float = 45.0, step_deg: float = 6.0, gripper: float = 30.0
               ) -> list[PlannedView]:
    """Up to ``count`` reachable poses (DOFBOT servo angles) from which the camera, placed
    with ``hand_eye`` (the seed's or a previous estimate; 4 x 4, mm), sees the tag centred
    at ``tag_xyz_mm`` (arm frame; lying face up, edge ``tag_size_mm``) whole, at least
    ``margin_px`` inside the image, ``depth_mm`` away along the view, and at most
    ``max_tilt_deg`` off the tag's normal. Candidates are a grid (``step_deg``) over the
    base yaw within ``yaw_span_deg`` of facing the tag and servos 2-4; the views chosen
    are spread as far apart as possible in base yaw, camera pitch and position (so that
    the rotations turn about two axes), and ordered for short moves from ``start``."""
    kin = kin or DofbotKinematics()
    tag = np.asarray(tag_xyz_mm, float)
    he = hand_eye_pair(hand_eye)
    k = np.asarray(camera.camera_matrix, float)
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    w, h = camera.width, camera.height
    corners = tag_object_points(tag_size_mm) + tag
    face = 90.0 + math.degrees(math.atan2(-tag[0], tag[1]))  # servo 1 facing the tag
    cos_tilt = math.cos(math.radians(max_tilt_deg))
    ranges = kin.limits.ranges()
    # the arm's plane at servo 1 = 90 once; any other base yaw turns it about z
    grid = np.arange(10.0, 170.0 + 1e-9, step_deg)
    planar, rots, origins = [], [], []
    for s2 in grid:
        for s3 in grid:
            for s4 in grid:
                q = (90.0, float(s2), float(s3), float(s4), 90.0)
                if any(not lo <= v <= hi for v, (lo, hi) in zip(q[1:], ranges[1:])):
                    continue
                r, o = camera_pose(q, he)
                planar.append(q[1:4])
                rots.append(r)
                origins.append(o)
    r0, o0 = np.array(rots), np.array(origins)
    feats, cands = [], []
    lo1, hi1 = ranges[0]
    for s1 in np.arange(face - yaw_span_deg, face + yaw_span_deg + 1e-9, step_deg / 1.5):
        if not lo1 <= s1 <= hi1:
            continue
        a = math.radians(s1 - 90.0)
        rz = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0],
                       [0.0, 0.0, 1.0]])
        rm = rz @ r0  # M x 3 x 3
        o = o0 @ rz.T
        pc = np.einsum("mkj,mji->mki", corners[None, :, :] - o[:, None, :], rm)
        z = pc[..., 2]
        ok = (z.min(axis=1) >= depth_mm[0]) & (z.max(axis=1) <= depth_mm[1])
        zs = np.where(z > 1e-6, z, 1e-6)
        u = fx * pc[..., 0] / zs + cx
        v = fy * pc[..., 1] / zs + cy
        ok &= (u.min(axis=1) >= margin_px) & (u.max(axis=1) <= w - 1 - margin_px)
        ok &= (v.min(axis=1) >= margin_px) & (v.max(axis=1) <= h - 1 - margin_px)
        ok &= -rm[:, 2, 2] >= cos_tilt  # not too far off looking straight down
        ok &= o[:, 2] >= tag[2] + 60.0
        for m in ok.nonzero()[0]:
            q = (float(s1), *planar[m], 90.0)
            if kin.forward(q).z < tag[2] + 30.0:  # the gripper stays clear of the tag
                continue
            pitch = math.degrees(math.atan2(-rm[m, 2, 2], math.hypot(rm[m, 0, 2], rm[m, 1, 2])))
            feats.append((s1, pitch, o[m, 0] / 5.0, o[m, 1] / 5.0, o[m, 2] / 5.0))
            cands.append(q)
    if not cands:
        return []
    f = np.array(feats)
    f = (f - f.mean(axis=0)) / np.maximum(f.std(axis=0), 1e-9)
    ref = np.array(start[:5], float) if start is not None else None
    if ref is None:
        first = 0
    else:
        first = int(np.argmin([np.abs(np.subtract(c, ref)).max() for c in cands]))
    chosen = [first]
    dist = np.linalg.norm(f - f[first], axis=1)
    while len(chosen) < min(count, len(cands)):
        nxt = int(np.argmax(dist))
        if dist[nxt] <= 0:
            break
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(f - f[nxt], axis=1))
    # short moves: nearest neighbour (largest servo change) from the start
    order, left = [], list(chosen)
    cur = ref if ref is not None else np.array(cands[first])
    while left:
        j = min(left, key=lambda i: np.abs(np.subtract(cands[i], cur)).max())
        order.append(j)
        left.remove(j)
        cur = np.array(cands[j])
    return [PlannedView(f"view{n + 1}", (*cands[i], float(gripper)))
            for n, i in enumerate(order)]


# ----------------------------------------------------------------------------- the solve


@dataclass(frozen=True)
class ViewResidual:
    """One view's fit: seen or not, kept or an outlier, its corners' RMS and largest
    reprojection error (px) and the RMS as a distance at the tag (mm: px x depth / f)."""

    name: str
    seen: bool
    inlier: bool = False
    rms_px: float = float("nan")
    max_px: float = float("nan")
    rms_mm: float = float("nan")


@dataclass
class HandEyeResult:
    """The solved hand-eye transform ``hand_eye`` (4 x 4, mm: the optical frame in the
    gripping-point frame), the tag's pose in the arm frame ``tag_in_arm`` (4 x 4, mm), the
    per-view residuals, the fit's RMS/largest error (px, and mm at the tag), the OpenCV method
    whose start was refined and its start (``initial``), the rotation spread (deg: the RMS of
    the relative rotations about their two strongest axes) and the standard deviations of the
    hand-eye's translation (mm) and rotation (deg) from the fit's covariance."""

    hand_eye: np.ndarray
    tag_in_arm: np.ndarray
    views: list[ViewResidual]
    rms_px: float
    max_px: float
    rms_mm: float
    method: str
    initial: np.ndarray
    spread_deg: tuple[float, float]
    sigma_t_mm: float = float("nan")
    sigma_r_deg: float = float("nan")
    tag_size_mm: float = 0.0
    image_size: tuple[int, int] = (0, 0)
    extra: dict = field(default_factory=dict)

    @property
    def kept(self) -> list[str]:
        return [v.name for v in self.views if v.seen and v.inlier]

    @property
    def outliers(self) -> list[str]:
        return [v.name for v in self.views if v.seen and not v.inlier]

    @property
    def not_seen(self) -> list[str]:
        return [v.name for v in self.views if not v.seen]


def rotation_spread_deg(hands: Sequence[np.ndarray]) -> tuple[float, float]:
    """How much the hand turned, about its two strongest distinct axes (deg): the square roots
    of the two largest eigenvalues of the mean outer product of the relative rotation vectors
    between every pair of poses (hand frame). The second is small when every rotation is about
    one axis (or parallel ones): AX = XB then leaves part of X undetermined."""
    vecs = []
    for i in range(len(hands)):
        for j in range(i + 1, len(hands)):
            rel = hands[i][:3, :3].T @ hands[j][:3, :3]
            vecs.append(np.degrees(_rvec(rel)))
    if not vecs:
        return 0.0, 0.0
    v = np.array(vecs)
    ev = np.sort(np.linalg.eigvalsh(v.T @ v / len(v)))[::-1]
    return float(math.sqrt(max(ev[0], 0.0))), float(math.sqrt(max(ev[1], 0.0)))


def _pnp(obj: np.ndarray, ideal: np.ndarray, k: np.ndarray) -> np.ndarray | None:
    """The tag's pose in the camera (4 x 4, mm) from its ideal-pixel corners, or None."""
    import cv2

    ok, rv, tv = cv2.solvePnP(obj.reshape(-1, 1, 3), ideal.reshape(-1, 1, 2), k, np.zeros(5),
                              flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return None
    rv, tv = cv2.solvePnPRefineLM(obj.reshape(-1, 1, 3), ideal.reshape(-1, 1, 2), k,
                                  np.zeros(5), rv, tv)
    if float(np.ravel(tv)[2]) <= 0:
        return None
    return transform(_rodrigues(rv), tv.reshape(3))


def _mean_pose(poses: Sequence[np.ndarray]) -> np.ndarray:
    """A mean of 4 x 4 poses: the rotation nearest the mean rotation matrix, the mean origin."""
    rs = np.mean([p[:3, :3] for p in poses], axis=0)
    u, _, vt = np.linalg.svd(rs)
    r = u @ vt
    if np.linalg.det(r) < 0:
        u[:, -1] *= -1
        r = u @ vt
    return transform(r, np.mean([p[:3, 3] for p in poses], axis=0))


def _residuals(params: np.ndarray, hands: np.ndarray, obj: np.ndarray, obs: np.ndarray,
               k: np.ndarray) -> np.ndarray:
    """Reprojection errors (px, 2 per corner per view) for X = params[:6] and the tag's pose
    in the arm frame params[6:] (rotation vectors, mm)."""
    rx, tx = _rodrigues(params[0:3]), params[3:6]
    rt, tt = _rodrigues(params[6:9]), params[9:12]
    pw = obj @ rt.T + tt  # tag corners in the arm frame (4 x 3)
    rc = hands[:, :3, :3] @ rx  # camera rotation per view (n x 3 x 3)
    oc = np.einsum("nij,j->ni", hands[:, :3, :3], tx) + hands[:, :3, 3]
    d = pw[None, :, :] - oc[:, None, :]  # n x 4 x 3
    pc = np.einsum("nkj,nji->nki", d, rc)  # (R^T d) per corner
    z = pc[..., 2]
    u = k[0, 0] * pc[..., 0] / z + k[0, 2]
    v = k[1, 1] * pc[..., 1] / z + k[1, 2]
    return np.stack([u - obs[..., 0], v - obs[..., 1]], axis=-1).ravel()


def _pack(x: np.ndarray, tag: np.ndarray) -> np.ndarray:
    return np.concatenate([_rvec(x[:3, :3]), x[:3, 3], _rvec(tag[:3, :3]), tag[:3, 3]])


def _unpack(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return transform(_rodrigues(p[0:3]), p[3:6]), transform(_rodrigues(p[6:9]), p[9:12])


_METHODS = ("TSAI", "PARK", "HORAUD", "DANIILIDIS")


def _opencv_starts(hands: list[np.ndarray], tags: list[np.ndarray]) -> list[tuple[str, np.ndarray]]:
    """``cv2.calibrateHandEye`` with each method: (name, X 4 x 4) for those that answer."""
    import cv2

    rg = [h[:3, :3] for h in hands]
    tg = [h[:3, 3].reshape(3, 1) for h in hands]
    rc = [t[:3, :3] for t in tags]
    tc = [t[:3, 3].reshape(3, 1) for t in tags]
    out = []
    for name in _METHODS:
        try:
            r, t = cv2.calibrateHandEye(rg, tg, rc, tc,
                                        method=getattr(cv2, f"CALIB_HAND_EYE_{name}"))
        except cv2.error:
            continue
        if np.all(np.isfinite(r)) and np.all(np.isfinite(t)):
            out.append((name.lower(), transform(r, t.reshape(3))))
    return out


def solve_hand_eye(views: Sequence[HandEyeView], camera: CameraModel, tag_size_mm: float, *,
                   kin: DofbotKinematics | None = None, min_views: int = 8,
                   min_spread_deg: float = 5.0, outlier_px: float = 1.5,
                   outlier_factor: float = 4.0, max_rms_px: float = 1.0) -> HandEyeResult:
    """Solve the hand-eye transform from ``views`` (see the module docstring): ``camera`` the
    wrist camera's model (raw pixels), ``tag_size_mm`` the tag's black-square edge, ``kin`` the
    arm's kinematics. Raises ``HandEyeError`` when it cannot be trusted."""
    if camera.fisheye:
        raise HandEyeError("hand-eye calibration supports the plumb_bob camera model only, not "
                           "equidistant (fisheye)")
    if not tag_size_mm > 0:
        raise HandEyeError(f"the tag size must be > 0 mm, got {tag_size_mm!r}")
    kin = kin or DofbotKinematics()
    k = np.asarray(camera.camera_matrix, float)
    obj = tag_object_points(tag_size_mm)
    seen: list[int] = []
    hands, tags, ideal = [], [], []
    for i, v in enumerate(views):
        if v.corners is None:
            continue
        c = np.asarray(v.corners, float).reshape(4, 2)
        px = camera.undistort_points(c, new_matrix=k)
        t = _pnp(obj, px, k)
        if t is None:
            continue
        seen.append(i)
        hands.append(kin.camera_matrix(v.joints, np.eye(4)))
        tags.append(t)
        ideal.append(px)
    if len(seen) < min_views:
        raise HandEyeError(f"the tag was seen in {len(seen)} of {len(views)} views; at least "
                           f"{min_views} are needed")
    spread = rotation_spread_deg(hands)
    if spread[1] < min_spread_deg:
        raise HandEyeError(
            f"too little rotation diversity: the views turn {spread[0]:.1f} deg about one axis "
            f"but only {spread[1]:.1f} deg about any other (at least {min_spread_deg:g} deg "
            f"about two non-parallel axes is needed)")
    hands_a, obs_a = np.array(hands), np.array(ideal)
    starts = _opencv_starts(hands, tags)
    if not starts:
        raise HandEyeError("cv2.calibrateHandEye found no solution")
    best = None
    for name, x in starts:
        tag0 = _mean_pose([h @ x @ t for h, t in zip(hands, tags)])
        res = _residuals(_pack(x, tag0), hands_a, obj, obs_a, k)
        cost = float(np.mean(res ** 2)) if np.all(np.isfinite(res)) else math.inf
        if best is None or cost < best[0]:
            best = (cost, name, x, tag0)
    _, method, x0, tag0 = best
    keep = np.ones(len(seen), bool)
    from scipy.optimize import least_squares

    p = _pack(x0, tag0)
    for _ in range(4):
        fit = least_squares(_residuals, p, args=(hands_a[keep], obj, obs_a[keep], k),
                            method="lm", x_scale="jac")
        p = fit.x
        err = _residuals(p, hands_a, obj, obs_a, k).reshape(len(seen), 4, 2)
        rms = np.sqrt(np.mean(np.sum(err ** 2, axis=2), axis=1))
        bound = max(outlier_px, outlier_factor * float(np.median(rms[keep])))
        new = rms <= bound
        if np.array_equal(new, keep) or new.sum() < min_views:
            break
        keep = new
    x, tag_pose = _unpack(p)
    err = _residuals(p, hands_a, obj, obs_a, k).reshape(len(seen), 4, 2)
    dist = np.sqrt(np.sum(err ** 2, axis=2))
    rms = np.sqrt(np.mean(dist ** 2, axis=1))
    # depth of the tag's centre in each view, for the mm figures
    depth = np.array([(np.linalg.inv(h @ x) @ np.append(tag_pose[:3, 3], 1.0))[2]
                      for h in hands])
    f = float(np.mean([k[0, 0], k[1, 1]]))
    by_index = dict(zip(seen, range(len(seen))))
    out = []
    for i, v in enumerate(views):
        j = by_index.get(i)
        if j is None:
            out.append(ViewResidual(v.name, False))
        else:
            out.append(ViewResidual(v.name, True, bool(keep[j]), float(rms[j]),
                                    float(dist[j].max()), float(rms[j] * depth[j] / f)))
    kept = keep.nonzero()[0]
    sigma_t = sigma_r = float("nan")
    jac = fit.jac
    dof = max(1, jac.shape[0] - jac.shape[1])
    s2 = float(np.sum(fit.fun ** 2)) / dof
    try:
        cov = np.linalg.inv(jac.T @ jac) * s2
        sigma_r = math.degrees(math.sqrt(max(0.0, float(np.trace(cov[0:3, 0:3])))))
        sigma_t = math.sqrt(max(0.0, float(np.trace(cov[3:6, 3:6]))))
    except np.linalg.LinAlgError:
        pass
    result = HandEyeResult(
        x, tag_pose, out, float(np.sqrt(np.mean(dist[kept] ** 2))), float(dist[kept].max()),
        float(np.sqrt(np.mean((rms[kept] * depth[kept] / f) ** 2))), method, x0, spread,
        sigma_t, sigma_r, float(tag_size_mm), (int(camera.width), int(camera.height)))
    worst = max((v for v in out if v.seen and v.inlier), key=lambda v: v.rms_px)
    if len(kept) < min_views:
        raise HandEyeError(f"only {len(kept)} views fit (at least {min_views} are needed); "
                           f"outliers: {', '.join(result.outliers)}")
    if worst.rms_px > max_rms_px:
        raise HandEyeError(f"view {worst.name} is off by {worst.rms_px:.2f} px RMS, more than "
                           f"{max_rms_px:g} px (rms over the views {result.rms_px:.2f} px)")
    return result


# ----------------------------------------------------------------------------- the file


def hand_eye_to_dict(res: HandEyeResult) -> dict:
    """The hand-eye file's document (``save_hand_eye``)."""
    x = res.hand_eye
    return {
        "kind": FILE_KIND, "version": FILE_VERSION, "arm": "dofbot",
        "frame": "camera optical frame (OpenCV: x right, y down, z along the view) in the "
                 "gripping-point frame with servo 5 at 90; mm",
        "rotation": [[round(float(v), 10) for v in row] for row in x[:3, :3]],
        "t_mm": [round(float(v), 6) for v in x[:3, 3]],
        "tag_in_arm": {"rotation": [[round(float(v), 10) for v in row]
                                    for row in res.tag_in_arm[:3, :3]],
                       "t_mm": [round(float(v), 4) for v in res.tag_in_arm[:3, 3]],
                       "size_mm": float(res.tag_size_mm)},
        "fit": {"method": res.method, "views": len(res.views), "kept": len(res.kept),
                "outliers": res.outliers, "not_seen": res.not_seen,
                "rms_px": round(res.rms_px, 4), "max_px": round(res.max_px, 4),
                "rms_mm": round(res.rms_mm, 4),
                "spread_deg": [round(v, 2) for v in res.spread_deg],
                "sigma_t_mm": round(res.sigma_t_mm, 4), "sigma_r_deg": round(res.sigma_r_deg, 5)},
    }


def save_hand_eye(path: str | os.PathLike, res: HandEyeResult) -> None:
    """Write the hand-eye file (YAML) atomically: the old file or the whole new one."""
    from calib.files import write_yaml_atomic

    write_yaml_atomic(path, hand_eye_to_dict(res))


def hand_eye_from_dict(doc: object, where: str = "hand-eye file") -> np.ndarray:
    """The 4 x 4 hand-eye transform (mm) of a hand-eye document, validated: ``HandEyeError``
    naming what is wrong."""
    if not isinstance(doc, dict):
        raise HandEyeError(f"{where}: not a YAML mapping")
    if doc.get("kind") != FILE_KIND:
        raise HandEyeError(f"{where}: kind is {doc.get('kind')!r}, not {FILE_KIND!r} "
                           f"(write one with armsm calibrate hand-eye)")
    if doc.get("version") != FILE_VERSION:
        raise HandEyeError(f"{where}: version {doc.get('version')!r} is not {FILE_VERSION}")
    try:
        r = np.array(doc["rotation"], dtype=float)
        t = np.array(doc["t_mm"], dtype=float)
    except KeyError as exc:
        raise HandEyeError(f"{where}: no {exc.args[0]!r}") from None
    except (TypeError, ValueError):
        raise HandEyeError(f"{where}: rotation and t_mm must be numbers") from None
    if r.shape != (3, 3) or t.shape != (3,):
        raise HandEyeError(f"{where}: rotation must be 3 x 3 and t_mm 3 numbers, got "
                           f"{r.shape} and {t.shape}")
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(t))):
        raise HandEyeError(f"{where}: rotation and t_mm must be finite")
    if np.abs(r.T @ r - np.eye(3)).max() > 1e-6 or np.linalg.det(r) < 0:
        raise HandEyeError(f"{where}: rotation is not a rotation matrix (orthonormal, det +1)")
    if np.linalg.norm(t) > MAX_T_MM:
        raise HandEyeError(f"{where}: t_mm {t.tolist()} is {np.linalg.norm(t):.0f} mm from "
                           f"the wrist, more than {MAX_T_MM:g} mm")
    u, _, vt = np.linalg.svd(r)  # re-orthonormalise the rounded rotation
    return transform(u @ vt, t)


def load_hand_eye(path: str | os.PathLike) -> np.ndarray:
    """Read and validate a hand-eye file (``save_hand_eye``): the 4 x 4 transform (mm)."""
    import yaml

    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise HandEyeError(f"cannot read hand-eye file {path}: {exc.strerror}") from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise HandEyeError(f"{path}: not YAML: {str(exc).splitlines()[0]}") from None
    return hand_eye_from_dict(doc, str(path))


__all__ = ["FILE_KIND", "HandEyeError", "HandEyeResult", "HandEyeView", "PlannedView",
           "ViewResidual", "hand_eye_error", "hand_eye_from_dict", "hand_eye_to_dict",
           "hand_poses", "load_hand_eye", "plan_views", "rotation_spread_deg",
           "save_hand_eye", "solve_hand_eye", "tag_object_points", "transform"]
