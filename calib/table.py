"""Table calibration: from one image of tags at known places to pixel ↔ arm-frame millimetres.

Two methods, both from the same tag detections and layout:

``seed``
    The method of the port drop-off system (seed 001, sections 4.2.1–4.2.4), implemented
    faithfully but with consistent units: the origin tag's edge in pixels gives one
    pixel-to-millimetre ratio ``r``; a pixel (u, v) maps to ``X' = (x_o - (v - v_o) r,
    y_o - (u - u_o) r)`` (image up = arm +x, image left = arm +y, as the seed's camera was
    mounted; (u_o, v_o) is the origin tag's centre, (x_o, y_o) its arm position — the seed
    subtracted 150 *pixels* where 150 *mm* was meant); the reference tag at a known arm position
    gives the per-axis dilation ``k = |X'_ref| / |X_ref|`` and ``X = X' / k``. Exact only for a
    camera that looks straight down, aligned with the arm's axes, through a lens without
    distortion, and only on the table plane.

``projective``
    A plane homography from every corner and centre of every known tag (after undistortion when
    intrinsics are given), correct under tilt and rotation. With intrinsics the camera pose is
    solved too (``solvePnP``), so a point at a known height above the table (a brick's top) maps
    correctly.

Residuals at the known tags are reported; a calibration whose largest residual exceeds the limit,
or whose layout tags are not all visible, is refused with a message naming them.

Frames and units: arm frame in mm (x forward, y left, z up), table plane z = ``table_z_mm``;
images in OpenCV's pixel-centre convention; yaw in degrees, counter-clockwise seen from above,
from the arm's +x axis to the tag's +x axis (bottom-left → bottom-right corner).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from calib.files import (
    CalibrationFileError,
    CameraModel,
    camera_from_dict,
    camera_to_dict,
    read_yaml,
    write_yaml_atomic,
)
from vision.tags import tag_corners

TABLE_FILE_VERSION = 1
METHODS = ("projective", "seed")


class CalibrationError(ValueError):
    """A calibration that cannot be made or is refused (missing tags, residuals too large)."""


# ---------------------------------------------------------------------------------------------
# Layout
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LayoutTag:
    """A known tag lying flat on the table: arm-frame position (mm), yaw (deg), size (mm)."""

    id: int
    x_mm: float
    y_mm: float
    yaw_deg: float = 0.0
    size_mm: float = 30.0

    def corners_mm(self, table_z_mm: float = 0.0) -> np.ndarray:
        """Arm-frame corners (4 x 3, mm) of the black square on the table plane at
        ``table_z_mm``, AprilTag order (``vision.tags``, as the renderer places them)."""
        return tag_corners(self.x_mm, self.y_mm, self.yaw_deg, self.size_mm, table_z_mm)


@dataclass(frozen=True)
class Layout:
    """The layout file: tag family, default tag size, the seed method's origin and reference tag
    ids, the table height in the arm frame, and the known tags."""

    tags: dict[int, LayoutTag]
    family: str = "tag36h11"
    tag_size_mm: float = 30.0
    origin: int | None = None
    reference: int | None = None
    table_z_mm: float = 0.0


def _num(v: object, what: str, *, positive: bool = False) -> float:
    """A finite YAML number (not a string or a boolean); ``ValueError`` naming ``what``."""
    if not _finite_number(v):
        raise ValueError(f"{what} must be a finite number, not {v!r}")
    if positive and not v > 0:
        raise ValueError(f"{what} must be > 0, not {v!r}")
    return float(v)


def _finite_number(v: object) -> bool:
    """A YAML number (not a boolean) that is a finite float (a huge integer is not)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(float(v))
    except OverflowError:
        return False


def _tag_id(v: object, what: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise ValueError(f"{what} must be a tag id (an integer >= 0), not {v!r}")
    return v


def layout_from_dict(doc: object, source: str = "layout") -> Layout:
    """Validate and convert a layout document (see the module docstring of ``calib``): every
    number finite, sizes > 0, ids integers listed once, the family a known one."""
    from vision.families import FAMILIES

    if not isinstance(doc, dict):
        raise CalibrationFileError(f"{source}: not a YAML mapping")
    try:
        size = _num(doc.get("tag_size_mm", 30.0), "tag_size_mm", positive=True)
        tags: dict[int, LayoutTag] = {}
        items = doc.get("tags")
        if not isinstance(items, list) or not items:
            raise ValueError("'tags' must be a non-empty list")
        for i, t in enumerate(items):
            if not isinstance(t, dict):
                raise ValueError(f"tags[{i}] is not a mapping")
            for key in ("id", "x_mm", "y_mm"):
                if key not in t:
                    raise ValueError(f"tags[{i}] has no {key!r}")
            tag = LayoutTag(_tag_id(t["id"], f"tags[{i}].id"),
                            _num(t["x_mm"], f"tags[{i}].x_mm"),
                            _num(t["y_mm"], f"tags[{i}].y_mm"),
                            _num(t.get("yaw_deg", 0.0), f"tags[{i}].yaw_deg"),
                            _num(t.get("size_mm", size), f"tags[{i}].size_mm", positive=True))
            if tag.id in tags:
                raise ValueError(f"tag {tag.id} is listed twice")
            tags[tag.id] = tag
        origin = doc.get("origin")
        reference = doc.get("reference")
        for name, tid in (("origin", origin), ("reference", reference)):
            if tid is not None and _tag_id(tid, name) not in tags:
                raise ValueError(f"{name} tag {tid} is not in the tags list")
        family = doc.get("family", "tag36h11")
        if family not in FAMILIES:
            raise ValueError(f"family {family!r} is not one of {', '.join(FAMILIES)}")
        return Layout(tags, family, size, origin, reference,
                      _num(doc.get("table_z_mm", 0.0), "table_z_mm"))
    except (TypeError, ValueError) as exc:
        raise CalibrationFileError(f"{source}: {exc}") from None


BUILTIN_LAYOUTS = Path(__file__).resolve().parent / "layouts"


def load_layout(path: str | Path) -> Layout:
    """Read a layout YAML file; a bare name such as ``seed`` is a layout shipped with armsm
    (``calib/layouts/seed.yaml``: the seed system's table)."""
    if not Path(path).exists() and (BUILTIN_LAYOUTS / f"{path}.yaml").is_file():
        path = BUILTIN_LAYOUTS / f"{path}.yaml"
    return layout_from_dict(read_yaml(path), str(path))


# ---------------------------------------------------------------------------------------------
# Calibrations
# ---------------------------------------------------------------------------------------------
def tag_yaws_deg(corners_mm: np.ndarray) -> np.ndarray:
    """Yaws (N, deg, CCW from above, from arm +x) of tags from their 4 corners already mapped
    to the table (N x 4 x 2 mm, AprilTag order): ``TableCalibration.yaw_deg`` after the
    mapping, for N tags at once."""
    c = np.asarray(corners_mm, float).reshape(-1, 4, 2)
    ex = (c[:, 1] - c[:, 0]) + (c[:, 2] - c[:, 3])
    ey = (c[:, 3] - c[:, 0]) + (c[:, 2] - c[:, 1])
    return np.degrees(np.arctan2(ex[:, 1] - ey[:, 0], ex[:, 0] + ey[:, 1]))


@dataclass
class Residual:
    """Located minus known position of a layout tag (mm)."""

    id: int
    dx_mm: float
    dy_mm: float

    @property
    def error_mm(self) -> float:
        return math.hypot(self.dx_mm, self.dy_mm)


@dataclass
class TableCalibration:
    """Common part: how pixels map to the table. Subclasses implement ``_to_table``."""

    image_size: tuple[int, int]
    table_z_mm: float
    layout: Layout
    residuals: list[Residual] = field(default_factory=list)
    method: str = ""

    # -- mapping ------------------------------------------------------------------------------
    @property
    def maps_heights(self) -> bool:
        """Whether points above the table (``height_mm`` > 0) can be mapped: only with the
        camera's pose, i.e. a projective calibration made with the intrinsics."""
        return False

    def pixel_to_table(self, uv: Sequence[Sequence[float]] | np.ndarray,
                       height_mm: float = 0.0) -> np.ndarray:
        """Arm-frame (x, y) in mm (N x 2) of pixels (N x 2, pixel-centre) that show points
        ``height_mm`` above the table."""
        pts = np.asarray(uv, float).reshape(-1, 2)
        if not np.all(np.isfinite(pts)):
            raise ValueError("pixel coordinates must be finite")
        return self._to_table(pts, float(height_mm))

    def _to_table(self, pts: np.ndarray, height_mm: float) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def yaw_deg(self, corners: Sequence[Sequence[float]], height_mm: float = 0.0) -> float:
        """Yaw (deg, CCW from above, from arm +x) of a tag from its 4 image corners (AprilTag
        order): the mean direction of its two +x edges and of its two +y edges turned by -90
        degrees, all mapped to the table first."""
        return float(tag_yaws_deg(self.pixel_to_table(np.asarray(corners, float)[:4],
                                                      height_mm))[0])

    def check_image_size(self, size: tuple[int, int]) -> None:
        if tuple(size) != tuple(self.image_size):
            raise CalibrationError(f"image is {size[0]}x{size[1]} but the table calibration is "
                                   f"for {self.image_size[0]}x{self.image_size[1]}")

    # -- quality ------------------------------------------------------------------------------
    @property
    def max_residual_mm(self) -> float:
        return max((r.error_mm for r in self.residuals), default=0.0)

    @property
    def rms_residual_mm(self) -> float:
        if not self.residuals:
            return 0.0
        return math.sqrt(sum(r.error_mm ** 2 for r in self.residuals) / len(self.residuals))

    def to_dict(self) -> dict:
        """The calibration file's document (see ``save_table``)."""
        lay = self.layout
        return {
            "armsm_table_version": TABLE_FILE_VERSION,
            "method": self.method,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "image_width": int(self.image_size[0]),
            "image_height": int(self.image_size[1]),
            "table_z_mm": float(self.table_z_mm),
            "layout": {
                "family": lay.family, "tag_size_mm": lay.tag_size_mm, "origin": lay.origin,
                "reference": lay.reference, "table_z_mm": lay.table_z_mm,
                "tags": [{"id": t.id, "x_mm": t.x_mm, "y_mm": t.y_mm, "yaw_deg": t.yaw_deg,
                          "size_mm": t.size_mm} for t in lay.tags.values()],
            },
            "residuals": [{"id": r.id, "dx_mm": round(r.dx_mm, 4), "dy_mm": round(r.dy_mm, 4)}
                          for r in self.residuals],
            "rms_residual_mm": round(float(self.rms_residual_mm), 4),
            "max_residual_mm": round(float(self.max_residual_mm), 4),
        }


@dataclass
class SeedCalibration(TableCalibration):
    """The seed's origin tag + reference tag method (see the module docstring)."""

    origin_px: tuple[float, float] = (0.0, 0.0)
    origin_mm: tuple[float, float] = (0.0, 0.0)
    mm_per_px: float = 1.0
    dilation: tuple[float, float] = (1.0, 1.0)
    method: str = "seed"

    def estimate(self, pts: np.ndarray) -> np.ndarray:
        """The seed's X' (before the dilation correction)."""
        (u0, v0), (x0, y0), r = self.origin_px, self.origin_mm, self.mm_per_px
        return np.stack([x0 - (pts[:, 1] - v0) * r, y0 - (pts[:, 0] - u0) * r], axis=1)

    def _to_table(self, pts: np.ndarray, height_mm: float) -> np.ndarray:
        if height_mm:
            raise CalibrationError("the seed method maps the table plane only; use the "
                                   "projective method with camera intrinsics for --height")
        return self.estimate(pts) / np.asarray(self.dilation)

    def to_dict(self) -> dict:
        doc = super().to_dict()
        doc["seed"] = {"origin_px": [float(v) for v in self.origin_px],
                       "origin_mm": [float(v) for v in self.origin_mm],
                       "mm_per_px": float(self.mm_per_px),
                       "dilation": [float(v) for v in self.dilation]}
        return doc


@dataclass
class ProjectiveCalibration(TableCalibration):
    """Plane homography ``H`` (table mm → undistorted pixels) and, with intrinsics, the camera
    model and pose (``R_wc``: camera axes in the arm frame; ``t_wc``: camera centre, mm)."""

    H: np.ndarray = field(default_factory=lambda: np.eye(3))  # noqa: N815 - textbook name
    camera: CameraModel | None = None
    R_wc: np.ndarray | None = None  # noqa: N815
    t_wc: np.ndarray | None = None
    method: str = "projective"

    @property
    def maps_heights(self) -> bool:
        return self.R_wc is not None and self.camera is not None

    def _undistort(self, pts: np.ndarray) -> np.ndarray:
        if self.camera is None:
            return pts
        import cv2  # OpenCV where it is used: ``armsm graph`` loads this module, maps nothing

        k = self.camera.camera_matrix
        if self.camera.fisheye:  # the lens model's own inverse (hal.camerainfo)
            return self.camera.undistort_points(pts, k)
        return cv2.undistortPoints(pts.reshape(-1, 1, 2), k, self.camera.distortion,
                                   P=k).reshape(-1, 2)

    def _to_table(self, pts: np.ndarray, height_mm: float) -> np.ndarray:
        if self.R_wc is None or self.camera is None:
            if height_mm:
                raise CalibrationError("mapping points above the table (--height) needs the "
                                       "camera intrinsics: calibrate the table with --camera")
            h_inv = np.linalg.inv(self.H)
            p = np.hstack([pts, np.ones((len(pts), 1))]) @ h_inv.T
            return p[:, :2] / p[:, 2:3]
        k_inv = np.linalg.inv(self.camera.camera_matrix)
        ideal = self._undistort(pts)
        rays = np.hstack([ideal, np.ones((len(ideal), 1))]) @ k_inv.T @ self.R_wc.T
        z = self.table_z_mm + height_mm
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (z - self.t_wc[2]) / rays[:, 2]
        if np.any(~(t > 0)):
            raise CalibrationError("a pixel's viewing ray does not meet the plane at that height")
        return (self.t_wc[None, :] + rays * t[:, None])[:, :2]

    def table_to_pixel(self, xyz: Sequence[Sequence[float]] | np.ndarray) -> np.ndarray:
        """Pixels (N x 2) of arm-frame points (N x 3, or N x 2 on the table)."""
        p = np.asarray(xyz, float)
        if p.shape[-1] == 2:
            p = np.hstack([p.reshape(-1, 2), np.full((p.reshape(-1, 2).shape[0], 1),
                                                     self.table_z_mm)])
        p = p.reshape(-1, 3)
        if self.R_wc is None or self.camera is None:
            if np.any(np.abs(p[:, 2] - self.table_z_mm) > 1e-9):
                raise CalibrationError("points above the table need the camera intrinsics")
            q = np.hstack([p[:, :2], np.ones((len(p), 1))]) @ self.H.T
            return q[:, :2] / q[:, 2:3]
        import cv2

        pc = (p - self.t_wc) @ self.R_wc
        if self.camera.fisheye:
            return self.camera.project(pc)
        uv, _ = cv2.projectPoints(pc.reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                                  self.camera.camera_matrix, self.camera.distortion)
        return uv.reshape(-1, 2)

    def to_dict(self) -> dict:
        doc = super().to_dict()
        doc["homography"] = [[float(v) for v in row] for row in self.H]
        if self.camera is not None:
            doc["camera"] = camera_to_dict(self.camera)
        if self.R_wc is not None:
            doc["camera_pose"] = {"R_wc": [[float(v) for v in r] for r in self.R_wc],
                                  "t_wc_mm": [float(v) for v in self.t_wc]}
        return doc


# ---------------------------------------------------------------------------------------------
# Building a calibration from detections
# ---------------------------------------------------------------------------------------------
def _visible(detections: Sequence, layout: Layout, needed: Sequence[int]) -> dict[int, object]:
    seen = {}
    for d in detections:
        if d.id in layout.tags and d.id not in seen:
            seen[d.id] = d
    missing = sorted(i for i in needed if i not in seen)
    if missing:
        ids = ", ".join(str(i) for i in missing)
        raise CalibrationError(f"layout tag(s) {ids} not visible in the image "
                               f"(found: {', '.join(str(i) for i in sorted(seen)) or 'none'})")
    return seen


def _residuals(cal: TableCalibration, seen: dict[int, object]) -> list[Residual]:
    out = []
    for tid, d in sorted(seen.items()):
        (x, y), = cal.pixel_to_table([d.center])
        known = cal.layout.tags[tid]
        out.append(Residual(tid, float(x - known.x_mm), float(y - known.y_mm)))
    return out


def _check(cal: TableCalibration, max_residual_mm: float) -> TableCalibration:
    worst = max(cal.residuals, key=lambda r: r.error_mm, default=None)
    if worst is not None and worst.error_mm > max_residual_mm:
        raise CalibrationError(
            f"{cal.method} calibration refused: residual {worst.error_mm:.2f} mm at tag "
            f"{worst.id} exceeds {max_residual_mm:.2f} mm (rms {cal.rms_residual_mm:.2f} mm); "
            "check the layout positions, the camera file or the method")
    return cal


def calibrate_table(detections: Sequence, layout: Layout, image_size: tuple[int, int], *,
                    method: str = "projective", camera: CameraModel | None = None,
                    max_residual_mm: float = 2.0) -> TableCalibration:
    """Calibrate from the tag ``detections`` of one image (objects with ``id``, ``center`` and
    ``corners`` in pixel-centre coordinates, e.g. ``vision.detect.TagDetection``).

    Every layout tag must be visible. ``camera`` (intrinsics) is used by the projective method
    (undistortion and camera pose); the seed method works on raw pixels, as the seed did.
    """
    if method not in METHODS:
        raise CalibrationError(f"unknown method {method!r} (projective or seed)")
    if camera is not None and (camera.width, camera.height) != tuple(image_size):
        raise CalibrationError(f"image is {image_size[0]}x{image_size[1]} but the camera "
                               f"calibration is for {camera.width}x{camera.height}")
    if method == "seed":
        cal = _seed(detections, layout, image_size)
    else:
        cal = _projective(detections, layout, image_size, camera)
    return _check(cal, max_residual_mm)


def _seed(detections: Sequence, layout: Layout, image_size: tuple[int, int]) -> SeedCalibration:
    if layout.origin is None or layout.reference is None:
        raise CalibrationError("the seed method needs 'origin' and 'reference' tags in the layout")
    seen = _visible(detections, layout, [layout.origin, layout.reference])
    o, ref = seen[layout.origin], seen[layout.reference]
    c = np.asarray(o.corners, float)
    side_px = (np.linalg.norm(c[0] - c[1]) + np.linalg.norm(c[1] - c[2])) / 2.0
    lo, lr = layout.tags[layout.origin], layout.tags[layout.reference]
    if abs(lr.x_mm) < 1e-9 or abs(lr.y_mm) < 1e-9:
        raise CalibrationError(f"the seed method needs the reference tag {lr.id} off both arm "
                               "axes (its dilation divides by x and y)")
    cal = SeedCalibration(tuple(image_size), layout.table_z_mm, layout,
                          origin_px=tuple(float(v) for v in o.center),
                          origin_mm=(lo.x_mm, lo.y_mm), mm_per_px=float(lo.size_mm / side_px))
    xr, yr = cal.estimate(np.asarray([ref.center], float))[0]
    cal.dilation = (float(abs(xr) / abs(lr.x_mm)), float(abs(yr) / abs(lr.y_mm)))
    cal.residuals = _residuals(cal, _all_visible(detections, layout))
    return cal


def _all_visible(detections: Sequence, layout: Layout) -> dict[int, object]:
    return _visible(detections, layout, list(layout.tags))


def _projective(detections: Sequence, layout: Layout, image_size: tuple[int, int],
                camera: CameraModel | None) -> ProjectiveCalibration:
    import cv2

    seen = _all_visible(detections, layout)
    if len(seen) < 2:
        raise CalibrationError("the projective method needs at least 2 layout tags "
                               f"(found {len(seen)})")
    obj, img = [], []
    for tid, d in sorted(seen.items()):
        corners = layout.tags[tid].corners_mm(layout.table_z_mm)
        obj.extend(corners)
        obj.append(corners.mean(axis=0))
        img.extend(np.asarray(d.corners, float))
        img.append(np.asarray(d.center, float))
    obj_w, img_px = np.asarray(obj, float), np.asarray(img, float)
    cal = ProjectiveCalibration(tuple(image_size), layout.table_z_mm, layout, camera=camera)
    ideal = cal._undistort(img_px)
    h, _ = cv2.findHomography(obj_w[:, :2], ideal, 0)
    if h is None or not np.all(np.isfinite(h)):
        raise CalibrationError("the tag corners do not determine a homography (collinear?)")
    cal.H = h / h[2, 2]
    if camera is not None:
        # OpenCV's PnP knows no fisheye model: solve it on the undistorted pixels
        pnp_px, pnp_d = ((ideal, np.zeros(5)) if camera.fisheye
                         else (img_px, camera.distortion))
        ok, rvec, tvec = cv2.solvePnP(obj_w.reshape(-1, 1, 3), pnp_px.reshape(-1, 1, 2),
                                      camera.camera_matrix, pnp_d, flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            raise CalibrationError("cannot solve the camera pose from the tags")
        rvec, tvec = cv2.solvePnPRefineLM(obj_w.reshape(-1, 1, 3), pnp_px.reshape(-1, 1, 2),
                                          camera.camera_matrix, pnp_d, rvec, tvec)
        r_cw, _ = cv2.Rodrigues(rvec)
        cal.R_wc = r_cw.T
        cal.t_wc = (-r_cw.T @ tvec).ravel()
    cal.residuals = _residuals(cal, seen)
    return cal


# ---------------------------------------------------------------------------------------------
# The calibration file
# ---------------------------------------------------------------------------------------------
def save_table(path: str | Path, cal: TableCalibration) -> None:
    """Write a table calibration file atomically (YAML, versioned)."""
    write_yaml_atomic(path, cal.to_dict())


def _mat(doc: dict, key: str, shape: tuple[int, ...], path: str) -> np.ndarray:
    if not isinstance(doc, dict):
        raise CalibrationFileError(f"{path}: field {key!r}: its section is not a mapping")
    try:
        raw = doc[key]
    except KeyError:
        raise CalibrationFileError(f"{path}: missing field {key!r}") from None
    if _has_non_number(raw):
        raise CalibrationFileError(f"{path}: field {key!r} is not numeric")
    try:
        m = np.asarray(raw, float)
    except (TypeError, ValueError, OverflowError):
        raise CalibrationFileError(f"{path}: field {key!r} is not numeric") from None
    if m.shape != shape or not np.all(np.isfinite(m)):
        raise CalibrationFileError(f"{path}: field {key!r} must be finite with shape {shape}")
    return m


def _has_non_number(v: object) -> bool:
    """Whether a YAML value holds anything but numbers (strings, booleans, None, mappings)."""
    if isinstance(v, (list, tuple)):
        return any(_has_non_number(x) for x in v)
    return isinstance(v, bool) or not isinstance(v, (int, float))


def _number(doc: dict, key: str, path: str, *, positive: bool = False) -> float:
    v = doc.get(key)
    if not _finite_number(v):
        raise CalibrationFileError(f"{path}: field {key!r} must be a finite number, not {v!r}")
    if positive and not v > 0:
        raise CalibrationFileError(f"{path}: field {key!r} must be > 0, not {v!r}")
    return float(v)


def _rotation(doc: dict, key: str, path: str) -> np.ndarray:
    """A 3 x 3 rotation matrix: orthonormal (to 1e-6) with determinant +1."""
    r = _mat(doc, key, (3, 3), path)
    if np.abs(r).max() > 1 + 1e-6 or not np.allclose(r.T @ r, np.eye(3), atol=1e-6) \
            or np.linalg.det(r) < 0:
        raise CalibrationFileError(f"{path}: field {key!r} is not a rotation (orthonormal, "
                                   "determinant +1)")
    return r


def load_table(path: str | Path) -> TableCalibration:
    """Read and validate a table calibration file: every field's type, shape and range (finite
    numbers, positive sizes and scales, an invertible homography, a rotation that is one), and
    that the file is complete (a camera with its pose, residuals matching their summary);
    ``CalibrationFileError`` names the file and the field."""
    p = str(path)
    doc = read_yaml(path)
    if not isinstance(doc, dict) or "armsm_table_version" not in doc:
        raise CalibrationFileError(f"{p}: not an armsm table calibration file")
    if isinstance(doc["armsm_table_version"], bool) \
            or doc["armsm_table_version"] != TABLE_FILE_VERSION:
        raise CalibrationFileError(f"{p}: table file version {doc['armsm_table_version']!r}, "
                                   f"this armsm reads version {TABLE_FILE_VERSION}")
    for key in ("method", "image_width", "image_height", "table_z_mm", "layout"):
        if key not in doc:
            raise CalibrationFileError(f"{p}: missing field {key!r}")
    if doc["method"] not in METHODS:
        raise CalibrationFileError(f"{p}: unknown method {doc['method']!r}")
    for key in ("image_width", "image_height"):
        v = doc[key]
        if isinstance(v, bool) or not isinstance(v, int) or not 0 < v <= 100_000:
            raise CalibrationFileError(f"{p}: field {key!r} must be an image size in pixels "
                                       f"(1 to 100000), not {v!r}")
    layout = layout_from_dict(doc["layout"], f"{p} (layout)")
    size = (doc["image_width"], doc["image_height"])
    z = _number(doc, "table_z_mm", p)
    residuals = _residuals_from(doc, p)
    ids = [r.id for r in residuals]
    if len(set(ids)) != len(ids) or not set(ids) <= set(layout.tags):
        raise CalibrationFileError(f"{p}: the residuals' tag ids {ids} are not distinct tags "
                                   f"of the layout {sorted(layout.tags)}")
    if doc["method"] == "seed":
        s = doc.get("seed")
        if not isinstance(s, dict):
            raise CalibrationFileError(f"{p}: missing field 'seed'")
        mm_per_px = float(_mat(s, "mm_per_px", (), p))
        dilation = _mat(s, "dilation", (2,), p)
        if not mm_per_px > 0:
            raise CalibrationFileError(f"{p}: field 'mm_per_px' must be > 0, not {mm_per_px}")
        if not np.all(dilation > 0):
            raise CalibrationFileError(f"{p}: field 'dilation' must be two numbers > 0, not "
                                       f"{[float(v) for v in dilation]}")
        return SeedCalibration(size, z, layout, residuals,
                               origin_px=tuple(float(v) for v in _mat(s, "origin_px", (2,), p)),
                               origin_mm=tuple(float(v) for v in _mat(s, "origin_mm", (2,), p)),
                               mm_per_px=mm_per_px,
                               dilation=tuple(float(v) for v in dilation))
    h = _mat(doc, "homography", (3, 3), p)
    scale = float(np.abs(h).max())
    det = float(np.linalg.det(h / scale)) if scale > 0 else 0.0  # scaled: no overflow
    if not (math.isfinite(det) and abs(det) > 1e-12):
        raise CalibrationFileError(f"{p}: field 'homography' is singular (not a plane mapping)")
    cal = ProjectiveCalibration(size, z, layout, residuals, H=h)
    if "camera" in doc:
        cal.camera = camera_from_dict(doc["camera"], f"{p} (camera)")
        if (cal.camera.width, cal.camera.height) != size:
            raise CalibrationFileError(f"{p}: the camera is {cal.camera.width}x"
                                       f"{cal.camera.height}, the table calibration "
                                       f"{size[0]}x{size[1]}")
    if "camera_pose" in doc:
        pose = doc["camera_pose"]
        if not isinstance(pose, dict):
            raise CalibrationFileError(f"{p}: field 'camera_pose' must be a mapping with R_wc "
                                       "and t_wc_mm")
        cal.R_wc = _rotation(pose, "R_wc", p)
        cal.t_wc = _mat(pose, "t_wc_mm", (3,), p)
        if cal.camera is None:
            raise CalibrationFileError(f"{p}: a camera_pose needs the camera intrinsics")
    elif cal.camera is not None:
        raise CalibrationFileError(f"{p}: missing field 'camera_pose' (a projective calibration "
                                   "with the camera has its pose; truncated file?)")
    return cal


def _residuals_from(doc: dict, p: str) -> list[Residual]:
    """The file's residuals, checked against its ``max_residual_mm`` when that is given."""
    items = doc.get("residuals", [])
    if not isinstance(items, list):
        raise CalibrationFileError(f"{p}: field 'residuals' must be a list")
    out = []
    for i, r in enumerate(items):
        if not isinstance(r, dict):
            raise CalibrationFileError(f"{p}: residuals[{i}] is not a mapping")
        tid = r.get("id")
        if isinstance(tid, bool) or not isinstance(tid, int):
            raise CalibrationFileError(f"{p}: residuals[{i}].id must be an integer tag id")
        out.append(Residual(tid, _number(r, "dx_mm", f"{p}: residuals[{i}]"),
                            _number(r, "dy_mm", f"{p}: residuals[{i}]")))
    errors = [r.error_mm for r in out]
    for key, value in (("max_residual_mm", max(errors, default=0.0)),
                       ("rms_residual_mm", math.sqrt(sum(e * e for e in errors) / len(errors))
                        if errors else 0.0)):
        if key in doc:
            stated = _number(doc, key, p)
            if abs(stated - value) > 1e-3 + 1e-4 * abs(stated):
                raise CalibrationFileError(f"{p}: the residuals ({value:.4f} mm) do not match "
                                           f"{key} {stated} (truncated or edited file?)")
    return out
