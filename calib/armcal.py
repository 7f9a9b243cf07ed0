"""The arm calibrates the camera: a fixed camera's pose in the arm frame, the offset of a tag on the
end effector, the table height and a layout of the table's tags, from images of that tag at poses
the arm reports — no ruler, no measured tag position.

Pure functions over numpy arrays (the arm and camera are driven by ``armsm.armcal``). Frames and
units (``shared/reference/frames.md``): the arm frame in mm (Dobot: x forward, y left, z up);
tool poses ``(x, y, z, r)`` as the arm reports them (mm, r in degrees: the end effector's rotation
about z); images in OpenCV's pixel-centre convention, *raw* (distorted) pixels, corners in the
AprilTag order; the camera pose as ``R_wc`` (the camera's axes in the arm frame) and ``t_wc``
(its centre, mm), as ``calib.table.ProjectiveCalibration`` holds it.

The model. The tag lies face up on the end effector; its centre is the tool point plus the offset
``(dx, dy, dz)`` in the end effector's frame (x along the tool direction r, y 90° to its left,
z up), and its yaw is ``r + yaw``. Each corner ``k`` of the tag at pose ``i`` projects through the
camera (intrinsics and distortion known: ``cv2.projectPoints``) to a pixel; the unknowns — the
camera's rotation and translation (6) and ``dx, dy, yaw`` — minimise the sum of squared corner
reprojection errors over every pose (``scipy.optimize.least_squares``, its trust-region
method ``trf``, numeric Jacobian), from a start by ``cv2.solvePnP`` (SQPnP) on the tag centres,
the offset then estimated from that camera and the pose solved again from the corners, twice.
Outliers: a first fit with a Huber loss (``f_scale`` 1 px), then poses whose RMS corner error
exceeds the median by more than ``max(5 · 1.4826 · MAD, 1 px)`` are left out and the rest
refitted with plain least squares, until the set of kept poses stops changing.

What images cannot tell. (1) Moving the camera and the tag's height ``dz`` up by the same
amount changes no image (the arm turns the tag about vertical axes only), so ``dz`` — the tag
face's height above the tool point, known from how the card is fixed — is given (``tag_dz_mm``,
default 0), not solved; an error in it moves the camera's height by as much. (2) Nothing the
camera sees puts the table at a height but the table tags' apparent size, and a 30 mm tag's
corners, a few tenths of a pixel off, put it several mm off at a tilted camera: the table
height is best touched — the tool point's z resting on the table (``table_z_touch_mm``) —
and without a touch it is the median of the tags' own heights, refused when they disagree by
more than ``MAX_SIZE_HEIGHT_RANGE_MM``.

The table. Every other tag seen in the frames (at least ``MIN_TABLE_FRAMES`` of them) is a table
tag of known edge ``table_tag_size_mm`` lying flat: its corners (median over the frames; the
camera and the table do not move) are fitted, with the solved camera, as a horizontal square
(x, y, z, yaw) — its own height — and then as a square on the table plane (x, y, yaw): the
layout (``calib.table.Layout``). The result is the projective table calibration that
``armsm pick --table`` reads (camera model, camera pose, plane homography, layout, residuals),
plus a report (``arm_calibration`` in the file).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from calib.files import CameraModel
from calib.table import (
    CalibrationError,
    Layout,
    LayoutTag,
    ProjectiveCalibration,
    Residual,
)
from vision.tags import tag_corners

#: a table tag must be found in at least this many frames
MIN_TABLE_FRAMES = 3
#: fewest poses (tag seen, kept) a calibration is made from
MIN_POSES = 8
#: the kept poses' heights must span this much (mm) and their wrist angles r this much (deg)
MIN_HEIGHT_SPAN_MM = 10.0
MIN_WRIST_SPAN_DEG = 30.0
#: without a touch, the table tags' own heights (from their sizes) must agree this well (mm)
MAX_SIZE_HEIGHT_RANGE_MM = 3.0


class ArmCalibrationError(CalibrationError):
    """An arm-made calibration that cannot be made or is refused (one line, naming why)."""


def _pinhole_only(camera: CameraModel) -> None:
    """Refuse a fisheye lens model: this solver projects with ``cv2.projectPoints``."""
    if getattr(camera, "fisheye", False):
        raise ArmCalibrationError("the arm calibration takes plumb_bob or rational_polynomial "
                                  "intrinsics, not distortion_model equidistant (fisheye)")


# ---------------------------------------------------------------------------------------------
# Geometry
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class EffectorOffset:
    """Where the tag sits on the end effector: its centre's offset from the tool point in the end
    effector's frame (mm; x along the tool direction r, y 90° to its left, z up) and its yaw
    relative to r (degrees, counter-clockwise seen from above)."""

    dx_mm: float = 0.0
    dy_mm: float = 0.0
    dz_mm: float = 0.0
    yaw_deg: float = 0.0

    def as_dict(self) -> dict:
        return {"offset_mm": [round(self.dx_mm, 4), round(self.dy_mm, 4), round(self.dz_mm, 4)],
                "yaw_deg": round(self.yaw_deg, 4)}


def effector_tag_centres(poses: np.ndarray, offset: EffectorOffset) -> np.ndarray:
    """Arm-frame centres (N x 3, mm) of the end-effector tag for tool poses ``poses``
    (N x 4: x, y, z mm, r deg)."""
    p = np.asarray(poses, float).reshape(-1, 4)
    r = np.radians(p[:, 3])
    c, s = np.cos(r), np.sin(r)
    return np.stack([p[:, 0] + c * offset.dx_mm - s * offset.dy_mm,
                     p[:, 1] + s * offset.dx_mm + c * offset.dy_mm,
                     p[:, 2] + offset.dz_mm], axis=1)


def effector_tag_corners(poses: np.ndarray, offset: EffectorOffset,
                         size_mm: float) -> np.ndarray:
    """Arm-frame corners (N x 4 x 3, mm, AprilTag order) of the end-effector tag of black-square
    edge ``size_mm`` for tool poses ``poses`` (N x 4: x, y, z mm, r deg)."""
    p = np.asarray(poses, float).reshape(-1, 4)
    ctr = effector_tag_centres(p, offset)
    yaw = np.radians(p[:, 3] + offset.yaw_deg)
    ex = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=1)
    ey = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros_like(yaw)], axis=1)
    h = size_mm / 2.0
    signs = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float)  # as vision.tags orders them
    return ctr[:, None, :] + h * (signs[None, :, 0, None] * ex[:, None, :]
                                  + signs[None, :, 1, None] * ey[:, None, :])


def pose_from_rt(rvec: np.ndarray, tvec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R_wc, t_wc) of OpenCV's world-to-camera ``rvec``, ``tvec`` (x_cam = R x_world + t)."""
    r_cw, _ = cv2.Rodrigues(np.asarray(rvec, float).reshape(3, 1))
    return r_cw.T, (-r_cw.T @ np.asarray(tvec, float).reshape(3)).ravel()


def rt_from_pose(r_wc: np.ndarray, t_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's world-to-camera (``rvec``, ``tvec``) of a camera pose (R_wc, t_wc)."""
    r_cw = np.asarray(r_wc, float).T
    rvec, _ = cv2.Rodrigues(r_cw)
    return rvec.ravel(), (-r_cw @ np.asarray(t_wc, float)).ravel()


def project(points_w: np.ndarray, rvec: np.ndarray, tvec: np.ndarray, k: np.ndarray,
            dist: np.ndarray) -> np.ndarray:
    """Raw pixels (M x 2) of arm-frame points (M x 3, mm) through the camera."""
    pts = np.asarray(points_w, float).reshape(-1, 1, 3)
    uv, _ = cv2.projectPoints(pts, np.asarray(rvec, float), np.asarray(tvec, float), k, dist)
    return uv.reshape(-1, 2)


def pixel_rays(uv: np.ndarray, k: np.ndarray, dist: np.ndarray,
               r_wc: np.ndarray) -> np.ndarray:
    """Arm-frame viewing directions (M x 3, not normalised, z component of the camera frame 1)
    of raw pixels ``uv`` (M x 2)."""
    ideal = cv2.undistortPoints(np.asarray(uv, float).reshape(-1, 1, 2), k, dist).reshape(-1, 2)
    return np.hstack([ideal, np.ones((len(ideal), 1))]) @ np.asarray(r_wc, float).T


def rays_to_heights(uv: np.ndarray, z_mm: np.ndarray | float, k: np.ndarray, dist: np.ndarray,
                    r_wc: np.ndarray, t_wc: np.ndarray) -> np.ndarray:
    """Arm-frame (x, y) (M x 2, mm) where the viewing rays of raw pixels ``uv`` (M x 2) meet the
    horizontal planes ``z = z_mm`` (one height, or one per pixel); NaN where a ray does not."""
    d = pixel_rays(uv, k, dist, r_wc)
    z = np.broadcast_to(np.asarray(z_mm, float), (len(d),))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (z - t_wc[2]) / d[:, 2]
    out = t_wc[None, :2] + d[:, :2] * t[:, None]
    out[~(t > 0)] = np.nan
    return out


def quad_centre(corners: np.ndarray) -> np.ndarray:
    """Image centre of a tag (2,) from its 4 corners: where the diagonals cross (the projection
    of the square's centre, under perspective)."""
    c = np.asarray(corners, float).reshape(4, 2)
    p, r = c[0], c[2] - c[0]
    q, s = c[1], c[3] - c[1]
    den = r[0] * s[1] - r[1] * s[0]
    if abs(den) < 1e-12:
        return c.mean(axis=0)
    t = ((q[0] - p[0]) * s[1] - (q[1] - p[1]) * s[0]) / den
    return p + t * r


def tag_centre_px(corners: np.ndarray, k: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Raw pixel (2,) of a tag's centre from its 4 raw-pixel corners: the diagonals' crossing
    in undistorted coordinates (distortion bends them), distorted back."""
    ideal = cv2.undistortPoints(np.asarray(corners, float).reshape(-1, 1, 2), k, dist)
    x, y = quad_centre(ideal.reshape(4, 2))
    uv, _ = cv2.projectPoints(np.array([[[x, y, 1.0]]]), np.zeros(3), np.zeros(3), k, dist)
    return uv.reshape(2)


def _yaw_of_plane_corners(c: np.ndarray) -> float:
    """Yaw (deg) of a tag from its 4 corners' (x, y) on a plane, as ``TableCalibration.yaw_deg``
    takes it: the mean of its +x edges and of its +y edges turned by -90 degrees."""
    ex = (c[1] - c[0]) + (c[2] - c[3])
    ey = (c[3] - c[0]) + (c[2] - c[1])
    v = ex + np.array([ey[1], -ey[0]])
    return math.degrees(math.atan2(v[1], v[0]))


def _wrap_deg(a: np.ndarray | float) -> np.ndarray | float:
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def _circular_median_deg(a: np.ndarray) -> float:
    """A robust mean direction (deg): the median of the angles unwrapped about their circular
    mean."""
    a = np.radians(np.asarray(a, float))
    m = math.atan2(float(np.mean(np.sin(a))), float(np.mean(np.cos(a))))
    return math.degrees(m + float(np.median(_wrap_deg(np.degrees(a - m)))) * math.pi / 180.0)


# ---------------------------------------------------------------------------------------------
# Camera pose and tag offset
# ---------------------------------------------------------------------------------------------
@dataclass
class CameraSolution:
    """The solved camera pose (``R_wc``, ``t_wc``: arm frame, mm) and tag offset, with each
    pose's residuals: ``residual_px`` (RMS of its 4 corners' reprojection errors, px) and
    ``residual_mm`` (N x 2: where its observed tag centre's ray meets the tag's height, minus
    where the arm and the offset put it, arm-frame x, y mm), ``inliers`` (poses kept by the
    outlier rejection) and ``rounds`` (refits)."""

    R_wc: np.ndarray  # noqa: N815 - textbook name
    t_wc: np.ndarray
    offset: EffectorOffset
    residual_px: np.ndarray
    residual_mm: np.ndarray
    inliers: np.ndarray
    rounds: int = 0

    @property
    def error_mm(self) -> np.ndarray:
        """Each pose's residual length (mm)."""
        return np.hypot(self.residual_mm[:, 0], self.residual_mm[:, 1])


def _check_inputs(poses: np.ndarray, corners: np.ndarray, size_mm: float) -> None:
    if poses.ndim != 2 or poses.shape[1] != 4:
        raise ArmCalibrationError("poses must be N x 4 (x, y, z mm, r deg)")
    if corners.shape != (len(poses), 4, 2):
        raise ArmCalibrationError("corners must be N x 4 x 2 (pixels), one set per pose")
    if not (np.all(np.isfinite(poses)) and np.all(np.isfinite(corners))):
        raise ArmCalibrationError("poses and corners must be finite")
    if not (size_mm > 0 and math.isfinite(size_mm)):
        raise ArmCalibrationError(f"the tag size must be a positive length in mm, not {size_mm}")
    if len(poses) < 4:
        raise ArmCalibrationError(f"the tag was seen at {len(poses)} poses: at least 4 are "
                                  "needed to solve anything (and 8 for a calibration)")


def _initial(poses: np.ndarray, corners: np.ndarray, k: np.ndarray, dist: np.ndarray,
             size_mm: float, dz_mm: float) -> tuple[np.ndarray, np.ndarray, EffectorOffset]:
    """The start: SQPnP on the tag centres taken at the tool points, then twice the offset
    estimated from that camera and the pose solved again from every corner."""
    offset = EffectorOffset(0.0, 0.0, dz_mm, 0.0)
    centres = np.array([tag_centre_px(c, k, dist) for c in corners])
    obj = effector_tag_centres(poses, offset)
    ok, rvec, tvec = cv2.solvePnP(obj.reshape(-1, 1, 3), centres.reshape(-1, 1, 2), k, dist,
                                  flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        raise ArmCalibrationError("cannot find a start for the camera pose (solvePnP failed)")
    rvec, tvec = rvec.ravel(), tvec.ravel()
    for _ in range(2):
        r_wc, t_wc = pose_from_rt(rvec, tvec)
        z = poses[:, 2] + dz_mm
        on_plane = rays_to_heights(corners.reshape(-1, 2), np.repeat(z, 4), k, dist, r_wc, t_wc)
        on_plane = on_plane.reshape(-1, 4, 2)
        good = np.all(np.isfinite(on_plane), axis=(1, 2))
        if good.sum() < 3:
            break
        ctr = on_plane[good].mean(axis=1)
        rr = np.radians(poses[good, 3])
        dwx, dwy = ctr[:, 0] - poses[good, 0], ctr[:, 1] - poses[good, 1]
        lx = np.cos(rr) * dwx + np.sin(rr) * dwy
        ly = -np.sin(rr) * dwx + np.cos(rr) * dwy
        yaws = np.array([_yaw_of_plane_corners(c) for c in on_plane[good]]) - poses[good, 3]
        offset = EffectorOffset(float(np.median(lx)), float(np.median(ly)), dz_mm,
                                _circular_median_deg(yaws))
        obj = effector_tag_corners(poses, offset, size_mm).reshape(-1, 1, 3)
        ok, rvec2, tvec2 = cv2.solvePnP(obj, corners.reshape(-1, 1, 2), k, dist, rvec.copy(),
                                        tvec.copy(), useExtrinsicGuess=True,
                                        flags=cv2.SOLVEPNP_ITERATIVE)
        if ok:
            rvec, tvec = rvec2.ravel(), tvec2.ravel()
    return rvec, tvec, offset


def _unpack(p: np.ndarray, dz_mm: float) -> tuple[np.ndarray, np.ndarray, EffectorOffset]:
    return p[:3], p[3:6], EffectorOffset(float(p[6]), float(p[7]), dz_mm,
                                         math.degrees(float(p[8])))


def _corner_residuals(p: np.ndarray, poses: np.ndarray, corners: np.ndarray, k: np.ndarray,
                      dist: np.ndarray, size_mm: float, dz_mm: float) -> np.ndarray:
    rvec, tvec, off = _unpack(p, dz_mm)
    pts = effector_tag_corners(poses, off, size_mm).reshape(-1, 3)
    return (project(pts, rvec, tvec, k, dist) - corners.reshape(-1, 2)).ravel()


def per_pose_rms_px(p_corner_residuals: np.ndarray) -> np.ndarray:
    """RMS (px) of each pose's 4 corner errors from a flat residual vector (N*4*2)."""
    e = np.asarray(p_corner_residuals, float).reshape(-1, 4, 2)
    return np.sqrt(np.mean(np.sum(e * e, axis=2), axis=1))


def outlier_threshold_px(errors_px: np.ndarray, k: float = 5.0, floor_px: float = 1.0) -> float:
    """Poses whose RMS corner error exceeds this are outliers: the median plus
    ``max(k * 1.4826 * MAD, floor_px)``."""
    e = np.asarray(errors_px, float)
    med = float(np.median(e))
    mad = 1.4826 * float(np.median(np.abs(e - med)))
    return med + max(k * mad, floor_px)


def solve_camera(poses: Sequence[Sequence[float]] | np.ndarray,
                 corners: Sequence | np.ndarray, camera: CameraModel, size_mm: float, *,
                 dz_mm: float = 0.0, outlier_k: float = 5.0, outlier_floor_px: float = 1.0,
                 max_rounds: int = 5) -> CameraSolution:
    """The camera pose in the arm frame and the tag's offset on the end effector (``dz_mm``, the
    tag face's height above the tool point, is given: see the module docstring) from the tool
    ``poses`` (N x 4: x, y, z mm, r deg, as the arm reported them) and the tag's detected
    ``corners`` there (N x 4 x 2, raw pixels, AprilTag order), robust to outlying poses."""
    from scipy.optimize import least_squares

    poses = np.asarray(poses, float).reshape(-1, 4)
    corners = np.asarray(corners, float).reshape(-1, 4, 2)
    _pinhole_only(camera)
    _check_inputs(poses, corners, size_mm)
    if not math.isfinite(dz_mm):
        raise ArmCalibrationError(f"the tag's height on the end effector must be finite, "
                                  f"not {dz_mm}")
    k = np.asarray(camera.camera_matrix, float)
    dist = np.asarray(camera.distortion, float).ravel()
    rvec, tvec, off = _initial(poses, corners, k, dist, size_mm, dz_mm)
    p = np.concatenate([rvec, tvec, [off.dx_mm, off.dy_mm, math.radians(off.yaw_deg)]])

    def fit(p0: np.ndarray, keep: np.ndarray, loss: str) -> np.ndarray:
        res = least_squares(_corner_residuals, p0, method="trf", loss=loss, f_scale=1.0,
                            x_scale="jac", xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=400,
                            args=(poses[keep], corners[keep], k, dist, size_mm, dz_mm))
        return res.x

    keep = np.ones(len(poses), bool)
    p = fit(p, keep, "huber")
    rounds = 0
    for rounds in range(1, max_rounds + 1):  # noqa: B007 - reported
        err = per_pose_rms_px(_corner_residuals(p, poses, corners, k, dist, size_mm, dz_mm))
        new = err <= outlier_threshold_px(err[keep], outlier_k, outlier_floor_px)
        if new.sum() < 4:
            raise ArmCalibrationError("the poses do not agree on one camera pose: fewer than 4 "
                                      "are left after rejecting outliers")
        p = fit(p, new, "linear")
        changed = not np.array_equal(new, keep)
        keep = new
        if not changed:
            break
    err = per_pose_rms_px(_corner_residuals(p, poses, corners, k, dist, size_mm, dz_mm))
    rvec, tvec, off = _unpack(p, dz_mm)
    off = EffectorOffset(off.dx_mm, off.dy_mm, off.dz_mm, float(_wrap_deg(off.yaw_deg)))
    r_wc, t_wc = pose_from_rt(rvec, tvec)
    centres = np.array([tag_centre_px(c, k, dist) for c in corners])
    pred = effector_tag_centres(poses, off)
    seen = rays_to_heights(centres, pred[:, 2], k, dist, r_wc, t_wc)
    return CameraSolution(r_wc, t_wc, off, err, seen - pred[:, :2], keep, rounds)


# ---------------------------------------------------------------------------------------------
# The table: its height and its tags
# ---------------------------------------------------------------------------------------------
@dataclass
class TableTagFit:
    """A table tag located with the solved camera: arm-frame centre (x, y) on the table plane
    (mm), yaw (deg), edge (mm); ``own_z_mm``: the height its corners alone give (a tag lying on
    the table has ``own_z_mm`` close to the table's); ``frames``: frames it was found in;
    ``rms_px``: its corners' RMS reprojection error on the plane."""

    id: int
    x_mm: float
    y_mm: float
    yaw_deg: float
    size_mm: float
    own_z_mm: float
    frames: int
    rms_px: float


@dataclass
class TableFit:
    """The table plane's height (``table_z_mm``, arm frame) and its tags."""

    table_z_mm: float
    tags: list[TableTagFit]

    @property
    def own_z_range_mm(self) -> float:
        """How far apart the tags' own heights (from their sizes) are (mm)."""
        zs = [t.own_z_mm for t in self.tags]
        return max(zs) - min(zs) if zs else 0.0


def _tag_residuals(q: np.ndarray, obs: np.ndarray, size: float, z: float | None,
                   rvec: np.ndarray, tvec: np.ndarray, k: np.ndarray,
                   dist: np.ndarray) -> np.ndarray:
    zz = q[3] if z is None else z
    pts = tag_corners(q[0], q[1], math.degrees(q[2]), size, zz)
    return (project(pts, rvec, tvec, k, dist) - obs).ravel()


def locate_table_tags(observations: dict[int, Sequence[np.ndarray]], camera: CameraModel,
                      r_wc: np.ndarray, t_wc: np.ndarray, size_mm: float, *,
                      table_z_mm: float | None = None,
                      min_frames: int = MIN_TABLE_FRAMES) -> TableFit:
    """Fit the table tags (``observations``: tag id -> its 4 x 2 raw-pixel corners in each frame
    it was found in) with the camera at (``r_wc``, ``t_wc``): each tag's own height from its
    size (``own_z_mm``), then its (x, y, yaw) on the table plane at ``table_z_mm`` (a touch;
    None: the median of the tags' own heights). Tags found in fewer than ``min_frames`` frames
    are left out."""
    from scipy.optimize import least_squares

    _pinhole_only(camera)
    k = np.asarray(camera.camera_matrix, float)
    dist = np.asarray(camera.distortion, float).ravel()
    rvec, tvec = rt_from_pose(r_wc, t_wc)
    h = size_mm / 2.0
    local = np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]], float)
    found = []
    for tid, frames in sorted(observations.items()):
        if len(frames) < min_frames:
            continue
        obs = np.median(np.asarray(frames, float).reshape(-1, 4, 2), axis=0)
        ok, tr, tt = cv2.solvePnP(local.reshape(-1, 1, 3), obs.reshape(-1, 1, 2), k, dist,
                                  flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            continue
        r_tc, _ = cv2.Rodrigues(tr)
        ctr = r_wc @ tt.ravel() + t_wc
        x_axis = r_wc @ r_tc[:, 0]
        q0 = np.array([ctr[0], ctr[1], math.atan2(x_axis[1], x_axis[0]), ctr[2]])
        q = least_squares(_tag_residuals, q0, method="lm", xtol=1e-12, ftol=1e-12,
                          args=(obs, size_mm, None, rvec, tvec, k, dist)).x
        found.append((tid, obs, q, len(frames)))
    if not found:
        return TableFit(float("nan") if table_z_mm is None else float(table_z_mm), [])
    table_z = (float(np.median([q[3] for _, _, q, _ in found])) if table_z_mm is None
               else float(table_z_mm))
    tags = []
    for tid, obs, q, n in found:
        q0 = q[:3].copy()
        ctr = rays_to_heights(tag_centre_px(obs, k, dist)[None, :], table_z, k, dist, r_wc,
                              t_wc)[0]
        if np.all(np.isfinite(ctr)):
            q0[:2] = ctr
        q2 = least_squares(_tag_residuals, q0, method="lm", xtol=1e-12, ftol=1e-12,
                           args=(obs, size_mm, table_z, rvec, tvec, k, dist))
        rms = float(np.sqrt(np.mean(np.sum(q2.fun.reshape(-1, 2) ** 2, axis=1))))
        tags.append(TableTagFit(tid, float(q2.x[0]), float(q2.x[1]),
                                float(_wrap_deg(math.degrees(q2.x[2]))), float(size_mm),
                                float(q[3]), n, rms))
    return TableFit(table_z, tags)


# ---------------------------------------------------------------------------------------------
# Poses to visit
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PlannedPose:
    """A tool pose to visit (arm frame: x, y, z mm; r deg) and its name in the report."""

    name: str
    x: float
    y: float
    z: float
    r: float

    @property
    def target(self) -> tuple[float, float, float, float]:
        return self.x, self.y, self.z, self.r

    def __str__(self) -> str:
        return f"{self.name} ({self.x:.0f}, {self.y:.0f}, {self.z:.0f}, r {self.r:.0f})"


def plan_poses(area_mm: Sequence[float] = (180.0, 280.0, -120.0, 120.0),
               grid: Sequence[int] = (4, 3), heights_mm: Sequence[float] = (0.0, 50.0),
               wrist_deg: Sequence[float] = (-60.0, 0.0, 60.0)) -> list[PlannedPose]:
    """Poses over the rectangle ``area_mm`` = (x_min, x_max, y_min, y_max) of the arm frame:
    a ``grid`` = (nx, ny) of points at every height of ``heights_mm``, each visited with the
    wrist at every angle of ``wrist_deg`` relative to the arm's direction there (r = atan2(y, x)
    + angle, so that J4 = angle on a Magician). Ordered to keep moves short: height by height,
    rows back and forth. Reachability is not checked here (the arm does: ``check_target``)."""
    x0, x1, y0, y1 = (float(v) for v in area_mm)
    nx, ny = (int(v) for v in grid)
    if nx < 1 or ny < 1:
        raise ValueError("the grid needs at least one point each way")
    if not all(math.isfinite(v) for v in (x0, x1, y0, y1, *heights_mm, *wrist_deg)):
        raise ValueError("the area, heights and wrist angles must be finite")
    xs = np.linspace(x0, x1, nx) if nx > 1 else np.array([(x0 + x1) / 2])
    ys = np.linspace(y0, y1, ny) if ny > 1 else np.array([(y0 + y1) / 2])
    out: list[PlannedPose] = []
    row = 0
    for hi, z in enumerate(heights_mm):
        for x in (xs if hi % 2 == 0 else xs[::-1]):
            cols = ys if row % 2 == 0 else ys[::-1]
            row += 1
            for y in cols:
                base = math.degrees(math.atan2(y, x))
                angles = list(wrist_deg) if len(out) % 2 == 0 else list(wrist_deg)[::-1]
                for a in angles:
                    out.append(PlannedPose(f"P{len(out) + 1:02d}", float(x), float(y), float(z),
                                           float(base + a)))
    return out


# ---------------------------------------------------------------------------------------------
# From visited poses to a table calibration
# ---------------------------------------------------------------------------------------------
@dataclass
class PoseSample:
    """What one visited pose gave: its name, the tool pose the arm reported there (x, y, z mm,
    r deg), and every tag found in its frame(s) (id -> 4 x 2 raw-pixel corners, the mean over
    the frames of the pose that found it)."""

    name: str
    pose: tuple[float, float, float, float]
    tags: dict[int, np.ndarray] = field(default_factory=dict)


@dataclass
class PoseReport:
    """One pose in the report: ``seen`` (the end-effector tag was found), ``inlier`` (kept by the
    outlier rejection), its residuals in px and mm (NaN when not seen)."""

    name: str
    pose: tuple[float, float, float, float]
    seen: bool
    inlier: bool = False
    residual_px: float = float("nan")
    residual_mm: float = float("nan")

    def as_dict(self) -> dict:
        return {"name": self.name, "pose": [round(float(v), 3) for v in self.pose],
                "seen": self.seen, "inlier": self.inlier,
                "residual_px": None if math.isnan(self.residual_px) else round(self.residual_px,
                                                                               4),
                "residual_mm": None if math.isnan(self.residual_mm) else round(self.residual_mm,
                                                                               4)}


def identify_effector_tag(samples: Sequence[PoseSample], min_motion_px: float = 20.0) -> int:
    """The id of the tag that moves with the arm: the only one whose image centre moves by more
    than ``min_motion_px`` across the poses (the table's tags stay put)."""
    centres: dict[int, list[np.ndarray]] = {}
    for s in samples:
        for tid, c in s.tags.items():
            centres.setdefault(tid, []).append(np.asarray(c, float).reshape(4, 2).mean(axis=0))
    moving = []
    for tid, cs in centres.items():
        a = np.asarray(cs)
        if len(a) >= 2 and float(np.max(np.linalg.norm(a - np.median(a, axis=0), axis=1))) \
                > min_motion_px:
            moving.append(tid)
    if len(moving) == 1:
        return moving[0]
    if not moving:
        raise ArmCalibrationError("no tag moved with the arm (is the tag on the end effector "
                                  "seen by the camera?): give --tag-id")
    raise ArmCalibrationError(f"tags {', '.join(map(str, sorted(moving)))} all moved: "
                              "give --tag-id for the one on the end effector")


@dataclass
class ArmMadeCalibration(ProjectiveCalibration):
    """A projective table calibration made by the arm (``calibrate_with_arm``); the file it
    writes is the one ``load_table`` reads (method ``projective``), plus an ``arm_calibration``
    section (``report``): the end-effector tag and its offset, how the table height was found,
    every pose's residuals, the table tags' own heights."""

    report: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        doc = super().to_dict()
        doc["arm_calibration"] = self.report
        return doc


@dataclass
class ArmCalibrationResult:
    """Everything ``calibrate_with_arm`` found: the table calibration to write, the camera
    solution, the table fit, the effector tag's id and size, each pose's report, how the
    table height was found (``table_from``: ``"touch"`` or ``"tag sizes"``)."""

    calibration: ArmMadeCalibration
    camera: CameraSolution
    table: TableFit
    tag_id: int
    tag_size_mm: float
    poses: list[PoseReport]
    table_from: str

    @property
    def not_seen(self) -> list[str]:
        return [p.name for p in self.poses if not p.seen]

    @property
    def outliers(self) -> list[str]:
        return [p.name for p in self.poses if p.seen and not p.inlier]

    @property
    def kept(self) -> list[PoseReport]:
        return [p for p in self.poses if p.inlier]

    @property
    def rms_mm(self) -> float:
        e = [p.residual_mm for p in self.kept]
        return math.sqrt(sum(v * v for v in e) / len(e)) if e else float("nan")

    @property
    def max_mm(self) -> float:
        return max((p.residual_mm for p in self.kept), default=float("nan"))

    @property
    def rms_px(self) -> float:
        e = [p.residual_px for p in self.kept]
        return math.sqrt(sum(v * v for v in e) / len(e)) if e else float("nan")


def plane_homography(camera: CameraModel, r_wc: np.ndarray, t_wc: np.ndarray,
                     table_z_mm: float) -> np.ndarray:
    """The homography (3 x 3, normalised) from table (x, y) mm at ``z = table_z_mm`` to
    undistorted pixels, for the camera at (``r_wc``, ``t_wc``)."""
    r_cw = np.asarray(r_wc, float).T
    t_cw = -r_cw @ np.asarray(t_wc, float)
    h = np.asarray(camera.camera_matrix, float) @ np.column_stack(
        [r_cw[:, 0], r_cw[:, 1], r_cw[:, 2] * table_z_mm + t_cw])
    return h / h[2, 2]


def calibrate_with_arm(samples: Sequence[PoseSample], camera: CameraModel,
                       image_size: tuple[int, int], *, tag_id: int | None = None,
                       tag_size_mm: float = 30.0, table_tag_size_mm: float | None = None,
                       tag_dz_mm: float = 0.0, table_z_touch_mm: float | None = None,
                       skipped: Sequence[tuple[str, str]] = ()) -> ArmCalibrationResult:
    """The table calibration from the visited poses (``samples``; see the module docstring).

    ``tag_id``: the end-effector tag (None: the one tag that moves with the arm);
    ``tag_size_mm`` / ``table_tag_size_mm`` (default: the same): black-square edges;
    ``tag_dz_mm``: the tag face's height above the tool point (what images cannot tell: it
    places the camera vertically); ``table_z_touch_mm``: the tool point's z touching the table
    (None: the table height from the table tags' sizes, a few mm at best); ``skipped``: (pose
    name, reason) of poses not visited, for the report. Raises ``ArmCalibrationError`` when no
    calibration can be made; the quality bound is ``check_arm_calibration``'s."""
    _pinhole_only(camera)
    if not samples:
        raise ArmCalibrationError("no pose was visited (every one skipped or the run ended "
                                  "first): nothing to calibrate from")
    if (camera.width, camera.height) != tuple(image_size):
        raise ArmCalibrationError(f"the frames are {image_size[0]}x{image_size[1]} but the "
                                  f"intrinsics are for {camera.width}x{camera.height}")
    table_size = tag_size_mm if table_tag_size_mm is None else table_tag_size_mm
    if not (table_size > 0 and math.isfinite(table_size)):
        raise ArmCalibrationError(f"the table tag size must be a positive length in mm, "
                                  f"not {table_size}")
    if table_z_touch_mm is not None and not math.isfinite(table_z_touch_mm):
        raise ArmCalibrationError(f"the touched table height must be finite, "
                                  f"not {table_z_touch_mm}")
    if tag_id is None:
        tag_id = identify_effector_tag(samples)
    seen = [s for s in samples if tag_id in s.tags]
    if not seen:
        raise ArmCalibrationError(f"the end-effector tag {tag_id} was not seen at any pose")
    poses = np.array([s.pose for s in seen], float)
    corners = np.array([np.asarray(s.tags[tag_id], float).reshape(4, 2) for s in seen])
    sol = solve_camera(poses, corners, camera, tag_size_mm, dz_mm=tag_dz_mm)

    table_obs: dict[int, list[np.ndarray]] = {}
    for s in samples:
        for tid, c in s.tags.items():
            if tid != tag_id:
                table_obs.setdefault(tid, []).append(np.asarray(c, float).reshape(4, 2))
    table = locate_table_tags(table_obs, camera, sol.R_wc, sol.t_wc, table_size,
                              table_z_mm=table_z_touch_mm)
    if not table.tags:
        raise ArmCalibrationError("no table tag was seen in enough frames (at least "
                                  f"{MIN_TABLE_FRAMES}): the layout would be empty")
    table_from = "touch" if table_z_touch_mm is not None else "tag sizes"

    layout = Layout({t.id: LayoutTag(t.id, t.x_mm, t.y_mm, t.yaw_deg, t.size_mm)
                     for t in table.tags}, tag_size_mm=table_size, table_z_mm=table.table_z_mm)
    cal = ArmMadeCalibration(tuple(image_size), table.table_z_mm, layout, camera=camera,
                             R_wc=sol.R_wc, t_wc=sol.t_wc,
                             H=plane_homography(camera, sol.R_wc, sol.t_wc, table.table_z_mm))
    k, dist = np.asarray(camera.camera_matrix, float), np.asarray(camera.distortion, float)
    centres = {tid: tag_centre_px(np.median(np.asarray(table_obs[tid]), axis=0), k, dist)
               for tid in layout.tags}
    cal.residuals = []
    for tid in sorted(layout.tags):
        (x, y), = cal.pixel_to_table([centres[tid]])
        cal.residuals.append(Residual(tid, float(x - layout.tags[tid].x_mm),
                                      float(y - layout.tags[tid].y_mm)))

    reports, j = [], 0
    for s in samples:
        if tag_id in s.tags:
            reports.append(PoseReport(s.name, tuple(s.pose), True, bool(sol.inliers[j]),
                                      float(sol.residual_px[j]), float(sol.error_mm[j])))
            j += 1
        else:
            reports.append(PoseReport(s.name, tuple(s.pose), False))
    result = ArmCalibrationResult(cal, sol, table, int(tag_id), float(tag_size_mm), reports,
                                  table_from)
    cal.report = {
        "effector_tag": {"id": int(tag_id), "size_mm": float(tag_size_mm),
                         **sol.offset.as_dict()},
        "tag_dz_given_mm": float(tag_dz_mm),
        "table_z_from": table_from,
        "table_z_from_tag_sizes_mm": round(float(np.median([t.own_z_mm for t in table.tags])),
                                           3),
        "poses": [p.as_dict() for p in reports],
        "not_seen": result.not_seen,
        "outliers": result.outliers,
        "skipped": [{"name": n, "reason": r} for n, r in skipped],
        "rms_pose_residual_mm": round(result.rms_mm, 4),
        "max_pose_residual_mm": round(result.max_mm, 4),
        "rms_pose_residual_px": round(result.rms_px, 4),
        "table_tags": [{"id": t.id, "own_z_mm": round(t.own_z_mm, 3), "frames": t.frames,
                        "rms_px": round(t.rms_px, 4)} for t in table.tags],
    }
    return result


def check_arm_calibration(result: ArmCalibrationResult, max_residual_mm: float) -> None:
    """Refuse (``ArmCalibrationError``, one line naming why) a calibration made from too few or
    too similar poses, with too many outliers, a pose residual or a table tag residual over
    ``max_residual_mm``, or — without a touch — a table height the table tags' sizes disagree
    on by more than ``MAX_SIZE_HEIGHT_RANGE_MM``."""
    if not (max_residual_mm > 0 and math.isfinite(max_residual_mm)):
        raise ArmCalibrationError(f"the residual bound must be a positive number of mm, "
                                  f"not {max_residual_mm}")
    kept, seen = result.kept, [p for p in result.poses if p.seen]
    if len(kept) < MIN_POSES:
        raise ArmCalibrationError(f"refused: only {len(kept)} poses saw the tag and agree "
                                  f"(at least {MIN_POSES} are needed; not seen: "
                                  f"{', '.join(result.not_seen) or 'none'})")
    if len(seen) - len(kept) > 0.25 * len(seen):
        raise ArmCalibrationError(f"refused: {len(seen) - len(kept)} of {len(seen)} poses are "
                                  f"outliers ({', '.join(result.outliers)}): is the tag firmly "
                                  "fixed, and the arm homed?")
    zs = [p.pose[2] for p in kept]
    if max(zs) - min(zs) < MIN_HEIGHT_SPAN_MM:
        raise ArmCalibrationError(f"refused: the poses that saw the tag span "
                                  f"{max(zs) - min(zs):.0f} mm of height (at least "
                                  f"{MIN_HEIGHT_SPAN_MM:.0f} mm: use two or more --heights)")
    rs = np.radians([p.pose[3] for p in kept])
    spread = math.degrees(float(np.ptp(np.unwrap(rs))))
    if spread < MIN_WRIST_SPAN_DEG:
        raise ArmCalibrationError(f"refused: the wrist angles r span {spread:.0f} degrees (at "
                                  f"least {MIN_WRIST_SPAN_DEG:.0f}: the tag's offset cannot be "
                                  "told from the camera's position; use several --angles)")
    worst = max(kept, key=lambda p: p.residual_mm)
    if worst.residual_mm > max_residual_mm:
        raise ArmCalibrationError(
            f"refused: residual {worst.residual_mm:.2f} mm ({worst.residual_px:.2f} px) at pose "
            f"{worst.name} exceeds {max_residual_mm:.2f} mm (rms {result.rms_mm:.2f} mm over "
            f"{len(kept)} poses)")
    cal = result.calibration
    if cal.max_residual_mm > max_residual_mm:
        r = max(cal.residuals, key=lambda r: r.error_mm)
        raise ArmCalibrationError(f"refused: table tag {r.id} residual {r.error_mm:.2f} mm "
                                  f"exceeds {max_residual_mm:.2f} mm")
    spread = result.table.own_z_range_mm
    if result.table_from == "tag sizes" and spread > MAX_SIZE_HEIGHT_RANGE_MM:
        zs = [t.own_z_mm for t in result.table.tags]
        raise ArmCalibrationError(
            f"refused: the table tags' sizes put the table anywhere from {min(zs):.1f} to "
            f"{max(zs):.1f} mm (more than {MAX_SIZE_HEIGHT_RANGE_MM:.0f} mm apart): touch the "
            "table with the tool point and give its z (--table-z)")
