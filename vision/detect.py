"""AprilTag detection: a safe wrapper around ``dt_apriltags.Detector``.

Conventions (shared/reference/frames.md):

* Image coordinates are OpenCV's pixel-centre convention: the centre of the top-left pixel is
  (0, 0), x (u) to the right, y (v) down, in pixels. The C library reports points 0.5 px further
  right and down; this module subtracts that, and adds it to the principal point it hands over.
* ``corners`` are in the AprilTag order: bottom-left, bottom-right, top-right, top-left of the
  upright printed tag (counter-clockwise as seen on screen).
* ``angle_deg`` is ``atan2(dy, dx)`` of ``corners[1] - corners[0]`` (the tag's +x axis) in image
  coordinates, in degrees, (-180, 180]. Since v points down, a *positive* angle means the tag is
  turned *clockwise* as seen on screen; 0 is an upright tag.
* Poses are in millimetres, in the OpenCV camera frame (x right, y down, z along the optical
  axis). The tag frame has its origin at the tag centre, x towards the tag's right edge
  (bottom-left -> bottom-right), y towards its top edge and z out of the printed face, towards a
  camera that sees it: a tag lying face up on a table has z up. (This is OpenCV's square-marker /
  ViSP frame; the C library's own frame, y down and z into the tag, is this one turned 180° about
  x.) ``tag_size_mm`` is the edge of the black square (8 of the 10 cells of tag36h11).

Binding defects worked around (shared/reference/apriltag.md): ``decode_sharpening`` truncated to
an int, use-after-free in ``Detector.__del__``, numpy camera params rejected, one family per
detector, ``tag_family`` returned as bytes, image required 2-D contiguous uint8.
"""

from __future__ import annotations

import atexit
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from vision.families import FAMILIES

# OpenCV and the C library (dt_apriltags) are imported where they are used: the configuration
# and result classes here are loaded by commands that detect nothing (``armsm graph``).

#: The C library puts pixel centres at +0.5; OpenCV (and this project) at 0.
_LIB_OFFSET = 0.5
#: The library thresholds the (decimated) image in 4 x 4 pixel tiles.
_TILE = 4
#: The library segfaults on images whose decimated height is under 3 px (measured); no tag fits
#: in so few pixels anyway, so smaller images (and crops) give no detections without calling it.
_MIN_DECIMATED = 4


@dataclass(frozen=True)
class DetectorConfig:
    """Detector parameters (the C library's, plus a decision-margin filter).

    ``quad_decimate``: quads are found on an image decimated by this factor (1.0 = full
    resolution: slower, finds smaller tags); ``quad_sigma``: Gaussian blur (px) of that image;
    ``refine_edges``: snap edges to full-resolution gradients; ``decode_sharpening``: sharpening of
    the sampled bits (really applied, unlike the binding's int truncation); ``threads``: worker
    threads; ``min_white_black_diff``: the library's threshold step leaves a region out when the
    brightest and darkest pixels around it differ by less than this (grey levels, 0..255; the
    library's own default is 5); ``min_decision_margin``: detections with a smaller decision margin
    (a 0..255 grey level difference) are dropped.

    ``min_white_black_diff`` is 10 here, not the library's 5: with sensor noise of 1.5 grey levels
    the grey range of a flat 12 x 12 px neighbourhood is about 7, so at 5 every flat area of the
    image is thresholded into noise speckle that the quad search must then sort out; at 10 it is
    skipped. Measured (benchmarks/bench_detect_real.py): on every real photo of
    ``shared/realdata`` 10 finds the same tags with the same corners as 5, at decimate 1 and 2; on
    rendered 1280 x 720 and 1920 x 1080 frames with noise 1.5, full passes are 4-11x faster with
    the same detections (benchmarks/bench_vision_hd.py). A tag's own black-white contrast is
    tens of grey levels even in dim light.

    ``candidates``: how a whole image is searched. ``"none"`` (default): one library pass.
    ``"aruco"``: OpenCV's ``ArucoDetector`` (``DICT_APRILTAG_36h11``, one adaptive-threshold window
    of ``candidate_window_px`` px) finds candidate quads, decoded or not, on the image shrunk by
    ``candidate_decimate`` (an integer, area averaging); the library then runs on a grid-aligned
    crop around each candidate (margin ``8 * quad_decimate`` px, as for ``roi``), so corners,
    centres and ids are the library's (see ``detect``'s note on crops). Tag36h11 only. Tags that
    OpenCV does not see as a quad are missed: measure before relying on it
    (benchmarks/bench_vision_hd.py).
    """

    family: str = "tag36h11"
    quad_decimate: float = 2.0
    quad_sigma: float = 0.0
    refine_edges: bool = True
    decode_sharpening: float = 0.25
    threads: int = 1
    min_white_black_diff: int = 10
    min_decision_margin: float = 10.0
    candidates: str = "none"
    candidate_decimate: int = 2
    candidate_window_px: int = 13

    def __post_init__(self) -> None:
        if self.candidates not in ("none", "aruco"):
            raise ValueError(f"candidates must be 'none' or 'aruco', got {self.candidates!r}")
        if self.candidates == "aruco" and self.family != "tag36h11":
            raise ValueError(f"candidates='aruco' needs family 'tag36h11' (OpenCV's "
                             f"DICT_APRILTAG_36h11), got {self.family!r}")
        for name, least in (("candidate_decimate", 1), ("candidate_window_px", 3),
                            ("min_white_black_diff", 0)):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < least:
                raise ValueError(f"bad detector setting {name}={value!r} (an integer >= {least})")
        if self.family not in FAMILIES:
            raise ValueError(
                f"unknown tag family {self.family!r} (one family per detector; "
                f"known: {', '.join(FAMILIES)})"
            )
        checks = (
            ("quad_decimate", self.quad_decimate >= 1.0),
            ("quad_sigma", self.quad_sigma >= 0.0),
            ("decode_sharpening", self.decode_sharpening >= 0.0),
            ("threads", int(self.threads) == self.threads and self.threads >= 1),
            ("min_decision_margin", self.min_decision_margin >= 0.0),
        )
        for name, ok in checks:
            value = getattr(self, name)
            if not ok or not math.isfinite(value):
                raise ValueError(f"bad detector setting {name}={value!r}")

    def _native_key(self) -> tuple:
        return (
            self.family,
            float(self.quad_decimate),
            float(self.quad_sigma),
            bool(self.refine_edges),
            float(self.decode_sharpening),
            int(self.threads),
            int(self.min_white_black_diff),
        )

    def _big_enough(self, height: int, width: int) -> bool:
        """Whether the library can take this image: it crashes when the decimated one is tiny."""
        f = self.quad_decimate
        if f == 1.5:
            h, w = height // 3 * 2, width // 3 * 2
        else:
            step = max(1, int(f))
            h, w = 1 + (height - 1) // step, 1 + (width - 1) // step
        return min(h, w) >= _MIN_DECIMATED

    def roi_alignment(self) -> int:
        """Pixel grid (px) a region-of-interest crop must start on so that the detector sees
        the same decimation blocks and threshold tiles as on the full frame (the crop's
        detections are then the full frame's, bit for bit)."""
        if self.quad_decimate == 1.5:
            return 24  # 3 x 3 blocks -> 2 x 2 and 4 x 4 tiles; 6 px was measured not to suffice
        return _TILE * max(1, int(self.quad_decimate))


@dataclass(frozen=True)
class TagPose:
    """Tag pose in the camera frame: ``p_cam = R @ p_tag + t_mm`` (mm; frames in module doc)."""

    R: tuple[tuple[float, float, float], ...]
    t_mm: tuple[float, float, float]

    def matrix(self) -> np.ndarray:
        """The 4 x 4 homogeneous transform camera <- tag (translation in mm)."""
        m = np.eye(4)
        m[:3, :3] = self.R
        m[:3, 3] = self.t_mm
        return m


@dataclass(frozen=True)
class TagDetection:
    """One detected tag. Pixels in OpenCV's pixel-centre convention (see module doc).

    ``corners``: 4 (x, y) points, bottom-left, bottom-right, top-right, top-left of the upright tag;
    ``center``: the projected tag centre; ``angle_deg``: direction of corners[0] -> corners[1] in
    image coordinates (positive = clockwise on screen); ``timestamp``: the caller's, in seconds;
    ``pose``: set only when intrinsics and a tag size were given.
    """

    id: int
    family: str
    center: tuple[float, float]
    corners: tuple[tuple[float, float], ...]
    decision_margin: float
    hamming: int
    timestamp: float | None
    angle_deg: float
    pose: TagPose | None = None

    def corners_array(self) -> np.ndarray:
        """``corners`` as a 4 x 2 float array."""
        return np.asarray(self.corners, dtype=float)


def _detector_struct() -> type:
    """ctypes mirror of the head of the C library's ``struct apriltag_detector`` (apriltag.h,
    3.x) up to and including its ``qtp`` (quad threshold parameters) member, which the binding's
    own mirror stops short of."""
    import ctypes

    class QuadThreshParams(ctypes.Structure):
        _fields_ = [("min_cluster_pixels", ctypes.c_int), ("max_nmaxima", ctypes.c_int),
                    ("critical_rad", ctypes.c_float), ("cos_critical_rad", ctypes.c_float),
                    ("max_line_fit_mse", ctypes.c_float), ("min_white_black_diff", ctypes.c_int),
                    ("deglitch", ctypes.c_int)]

    class DetectorHead(ctypes.Structure):
        _fields_ = [("nthreads", ctypes.c_int), ("quad_decimate", ctypes.c_float),
                    ("quad_sigma", ctypes.c_float), ("refine_edges", ctypes.c_int),
                    ("decode_sharpening", ctypes.c_double), ("debug", ctypes.c_int),
                    ("qtp", QuadThreshParams)]

    return DetectorHead


#: The library's defaults of the quad threshold parameters, as ``apriltag_detector_create`` sets
#: them: read back before anything is written, they prove the mirror's layout is the library's.
_QTP_DEFAULTS = {"min_cluster_pixels": 5, "max_nmaxima": 10, "max_line_fit_mse": 10.0,
                 "min_white_black_diff": 5, "deglitch": 0}


def _set_min_white_black_diff(det: Any, value: int) -> None:
    """Set ``qtp.min_white_black_diff`` of a fresh binding ``Detector``, after checking that the C
    struct is laid out as mirrored (RuntimeError naming the mismatch otherwise)."""
    import ctypes

    head = ctypes.cast(det.tag_detector_ptr, ctypes.POINTER(_detector_struct())).contents
    seen = {k: getattr(head.qtp, k) for k in _QTP_DEFAULTS}
    if seen != _QTP_DEFAULTS or not math.isclose(head.qtp.cos_critical_rad,
                                                 math.cos(math.radians(10)), rel_tol=1e-6):
        raise RuntimeError(f"the AprilTag library's detector struct is not laid out as "
                           f"vision.detect expects (quad threshold parameters read {seen}); "
                           f"cannot set min_white_black_diff: use dt-apriltags 3.1.x")
    head.qtp.min_white_black_diff = int(value)


class _Native:
    """One C detector, destroyed in the right order (detector first, then its family)."""

    def __init__(self, settings: DetectorConfig) -> None:
        from dt_apriltags import Detector

        self.lock = threading.Lock()
        det = Detector(
            families=settings.family,
            nthreads=int(settings.threads),
            quad_decimate=float(settings.quad_decimate),
            quad_sigma=float(settings.quad_sigma),
            refine_edges=int(bool(settings.refine_edges)),
            decode_sharpening=float(settings.decode_sharpening),
        )
        # The binding stores int(decode_sharpening): 0.25 -> 0. Set the real value.
        det.tag_detector_ptr.contents.decode_sharpening = float(settings.decode_sharpening)
        self.det = det
        if settings.min_white_black_diff != _QTP_DEFAULTS["min_white_black_diff"]:
            try:
                _set_min_white_black_diff(det, settings.min_white_black_diff)
            except RuntimeError:
                self.close()
                raise

    def close(self, timeout: float = -1) -> None:
        if not self.lock.acquire(timeout=timeout):
            return  # a detection is still running (daemon thread at exit): leak rather than crash
        try:
            det = self.det
            if det.tag_detector_ptr is None:
                return
            libc = det.libc
            # The binding's __del__ frees the families first, then the detector reads them.
            libc.apriltag_detector_destroy.restype = None
            libc.apriltag_detector_destroy(det.tag_detector_ptr)
            det.tag_detector_ptr = None  # makes the binding's __del__ a no-op
            for name, family in det.tag_families.items():
                destroy = getattr(libc, f"{name}_destroy")
                destroy.restype = None
                destroy(family)
            det.tag_families = {}
        finally:
            self.lock.release()

    def __del__(self) -> None:
        try:
            self.close(timeout=1.0)
        except Exception:  # interpreter shutdown: modules may be half torn down
            pass


_NATIVE: dict[tuple, _Native] = {}
_NATIVE_LOCK = threading.Lock()


def _native_for(settings: DetectorConfig) -> _Native:
    key = settings._native_key()
    with _NATIVE_LOCK:
        native = _NATIVE.get(key)
        if native is None:
            native = _NATIVE[key] = _Native(settings)
        return native


@atexit.register
def release_detectors() -> None:
    """Destroy every cached C detector (safe order). Runs at exit; later detects recreate them."""
    with _NATIVE_LOCK:
        natives = list(_NATIVE.values())
        _NATIVE.clear()
    for native in natives:
        native.close(timeout=1.0)


def as_gray(image: Any) -> np.ndarray:
    """A 2-D contiguous uint8 grey image from a 2-D uint8 grey or H x W x 3 uint8 BGR array.

    Raises ValueError naming the problem for anything else (None, wrong dtype, shape, empty).
    """
    if image is None:
        raise ValueError("image is None (was the file read?)")
    if not isinstance(image, np.ndarray):
        raise ValueError(f"image must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ValueError(f"image must be uint8, got dtype {image.dtype}")
    if image.size == 0:
        raise ValueError(f"image is empty (shape {image.shape})")
    if image.ndim == 2:
        return np.ascontiguousarray(image)
    if image.ndim == 3 and image.shape[2] == 3:
        import cv2

        return cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_BGR2GRAY)
    raise ValueError(
        f"image must be 2-D grey (H, W) or 3-channel BGR (H, W, 3), got shape {image.shape}"
    )


def camera_tuple(camera: Any) -> tuple[float, float, float, float]:
    """``(fx, fy, cx, cy)`` px of ``camera``: an object with those attributes or four numbers;
    ``ValueError`` names what is wrong."""
    if all(hasattr(camera, name) for name in ("fx", "fy", "cx", "cy")):
        values = (camera.fx, camera.fy, camera.cx, camera.cy)
    else:
        values = tuple(np.asarray(camera, dtype=float).ravel())
    if len(values) != 4:
        raise ValueError(f"camera must be (fx, fy, cx, cy) in pixels, got {len(values)} values")
    fx, fy, cx, cy = (float(v) for v in values)
    if not all(math.isfinite(v) for v in (fx, fy, cx, cy)) or fx <= 0 or fy <= 0:
        raise ValueError(f"bad camera intrinsics fx={fx} fy={fy} cx={cx} cy={cy}")
    return fx, fy, cx, cy


def _aruco_for(window_px: int) -> Any:
    """A cached ``cv2.aruco.ArucoDetector`` for tag36h11 with one threshold window (px)."""
    with _NATIVE_LOCK:
        det = _ARUCO.get(window_px)
        if det is None:
            import cv2

            params = cv2.aruco.DetectorParameters()
            params.adaptiveThreshWinSizeMin = params.adaptiveThreshWinSizeMax = int(window_px)
            params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE
            dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
            det = _ARUCO[window_px] = cv2.aruco.ArucoDetector(dictionary, params)
        return det


_ARUCO: dict[int, Any] = {}

#: OpenCV's aruco corners of a tag36h11 marker, reordered to the AprilTag order (bottom-left,
#: bottom-right, top-right, top-left): aruco's bitmaps are the official tags turned 180 degrees
#: and its order is clockwise, so for one physical tag ``aruco = apriltag[[1, 0, 3, 2]]``
#: (shared/reference/apriltag.md) and the same permutation maps back.
ARUCO_TO_APRILTAG = (1, 0, 3, 2)


@dataclass(frozen=True)
class Candidate:
    """A quad that may be a tag: ``corners`` 4 x (x, y) px, pixel-centre convention, full-image
    coordinates; for a decoded one (``id`` set) in the AprilTag order, else as OpenCV found it."""

    id: int | None
    corners: tuple[tuple[float, float], ...]


def find_candidates(gray: np.ndarray, decimate: int = 2, window_px: int = 13) -> list[Candidate]:
    """Candidate tag36h11 quads in a 2-D uint8 ``gray`` image from OpenCV's aruco detector, run on
    the image shrunk ``decimate`` times (area averaging) with one adaptive-threshold window of
    ``window_px`` px: decoded markers first (``id`` set, AprilTag corner order), then the quads
    it rejected. A shrunk pixel i covers full pixels f*i .. f*i + f - 1, so its centre is at
    ``f * i + (f - 1) / 2`` in full-image pixel-centre coordinates (OpenCV's convention, which
    aruco's corners follow)."""
    import cv2

    f = int(decimate)
    img = gray
    if f > 1:
        h, w = gray.shape[0] // f, gray.shape[1] // f
        if min(h, w) < 8:
            return []
        img = cv2.resize(gray[:h * f, :w * f], (w, h), interpolation=cv2.INTER_AREA)
    corners, ids, rejected = _aruco_for(int(window_px)).detectMarkers(img)
    out = []
    order = list(ARUCO_TO_APRILTAG)
    for k, quad in enumerate(corners):
        pts = np.asarray(quad, dtype=float).reshape(4, 2)[order] * f + (f - 1) / 2.0
        out.append(Candidate(int(np.ravel(ids)[k]), tuple((float(x), float(y)) for x, y in pts)))
    for quad in rejected:
        pts = np.asarray(quad, dtype=float).reshape(4, 2) * f + (f - 1) / 2.0
        out.append(Candidate(None, tuple((float(x), float(y)) for x, y in pts)))
    return out


def _window(roi: Sequence[float], shape: tuple[int, int], align: int) -> tuple[int, ...] | None:
    """(x0, y0, x1, y1) requested (clipped) and the crop start snapped to the library's grid."""
    if len(roi) != 4 or not all(math.isfinite(float(v)) for v in roi):
        raise ValueError(f"roi must be (x0, y0, x1, y1) in pixels, got {roi!r}")
    x0, y0 = math.floor(float(roi[0])), math.floor(float(roi[1]))
    x1, y1 = math.ceil(float(roi[2])), math.ceil(float(roi[3]))
    if x1 <= x0 or y1 <= y0:
        raise ValueError(f"roi needs x1 > x0 and y1 > y0, got {roi!r}")
    h, w = shape
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if x1 <= x0 or y1 <= y0:
        return None
    return x0, y0, x1, y1, x0 - x0 % align, y0 - y0 % align


class TagDetector:
    """AprilTag detector for one family. Cheap to create: C detectors are cached per setting.

    Thread-safe (calls on the same settings are serialised). ``detect`` is pure: no file I/O.
    """

    def __init__(self, settings: DetectorConfig | None = None, **overrides: Any) -> None:
        """``TagDetector(DetectorConfig(...))`` or ``TagDetector(quad_decimate=1.0, ...)``."""
        if settings is None:
            settings = DetectorConfig(**overrides)
        elif overrides:
            raise ValueError("give either a DetectorConfig or keyword settings, not both")
        self._settings = settings
        self._native = _native_for(settings)

    @property
    def settings(self) -> DetectorConfig:
        return self._settings

    def __repr__(self) -> str:
        return f"TagDetector({self._settings!r})"

    def detect(
        self,
        image: np.ndarray,
        timestamp: float | None = None,
        camera: Any = None,
        tag_size_mm: float | None = None,
        roi: Sequence[float] | None = None,
    ) -> list[TagDetection]:
        """Detect tags in ``image`` (2-D uint8 grey or H x W x 3 uint8 BGR).

        ``camera``: pinhole intrinsics (fx, fy, cx, cy) in pixels, cx, cy in OpenCV's pixel-centre
        convention (a 4-sequence, or an object with those attributes); lens distortion is not
        modelled (detect on a rectified image, or undistort the corners yourself). With
        ``tag_size_mm`` (black-square edge, mm) each detection gets a ``pose``; give both or
        neither. ``roi`` = (x0, y0, x1, y1): integer pixel bounds, half-open like
        ``image[y0:y1, x0:x1]`` (clipped to the image; fractions rounded outwards); only tags
        whose centre lies in that window are returned, in full-image coordinates. The crop starts
        on the library's decimation/threshold grid (up to 8 * decimate - 1 px before x0, y0), so a
        tag at least 8 * decimate px inside the window normally gets its full-frame result to
        float precision; the C library's output also depends on the image size (through the order
        of cluster points), which can occasionally move a small tag's corners by ~0.1 px.
        Results are sorted by id, then centre (y, x).
        """
        gray = as_gray(image)
        if (camera is None) != (tag_size_mm is None):
            raise ValueError("give both camera and tag_size_mm for a pose, or neither")
        cam = None
        if camera is not None:
            cam = camera_tuple(camera)
            size = float(tag_size_mm)
            if not math.isfinite(size) or size <= 0:
                raise ValueError(f"tag_size_mm must be > 0, got {tag_size_mm!r}")
        settings = self._settings
        if roi is None and settings.candidates == "aruco":
            return self._detect_candidates(gray, timestamp, camera, tag_size_mm)
        ox = oy = 0
        keep = None
        if roi is not None:
            window = _window(roi, gray.shape, self._settings.roi_alignment())
            if window is None:
                return []
            x0, y0, x1, y1, ox, oy = window
            gray = np.ascontiguousarray(gray[oy:y1, ox:x1])
            keep = (x0 - 0.5, y0 - 0.5, x1 - 0.5, y1 - 0.5)

        if not self._settings._big_enough(*gray.shape):
            return []
        kwargs: dict[str, Any] = {}
        if cam is not None:
            fx, fy, cx, cy = cam
            lib_cam = (fx, fy, cx + _LIB_OFFSET - ox, cy + _LIB_OFFSET - oy)
            kwargs = {"estimate_tag_pose": True, "camera_params": lib_cam, "tag_size": size}
        while True:
            native = self._native
            with native.lock:
                if native.det.tag_detector_ptr is not None:
                    raw = native.det.detect(gray, **kwargs)
                    break
            self._native = _native_for(self._settings)  # released (atexit): build a fresh one

        out = []
        for r in raw:
            if r.decision_margin < self._settings.min_decision_margin:
                continue
            shift = np.array([ox - _LIB_OFFSET, oy - _LIB_OFFSET])
            corners = np.asarray(r.corners, dtype=float) + shift
            center = np.asarray(r.center, dtype=float) + shift
            if keep is not None and not (
                keep[0] <= center[0] < keep[2] and keep[1] <= center[1] < keep[3]
            ):
                continue
            dx, dy = corners[1] - corners[0]
            angle = math.degrees(math.atan2(dy, dx))
            pose = None
            if cam is not None:
                # library frame (y down, z into the tag) -> ours (y up, z out of the face)
                rot = np.asarray(r.pose_R, dtype=float) * np.array([1.0, -1.0, -1.0])
                pose = TagPose(
                    R=tuple(tuple(float(v) for v in row) for row in rot),
                    t_mm=tuple(float(v) for v in np.asarray(r.pose_t, dtype=float).ravel()),
                )
            family = r.tag_family
            out.append(
                TagDetection(
                    id=int(r.tag_id),
                    family=family.decode() if isinstance(family, bytes) else str(family),
                    center=(float(center[0]), float(center[1])),
                    corners=tuple((float(x), float(y)) for x, y in corners),
                    decision_margin=float(r.decision_margin),
                    hamming=int(r.hamming),
                    timestamp=None if timestamp is None else float(timestamp),
                    angle_deg=angle + 360.0 if angle <= -180.0 else angle,
                    pose=pose,
                )
            )
        out.sort(key=lambda d: (d.id, d.center[1], d.center[0]))
        return out

    def _detect_candidates(self, gray: np.ndarray, timestamp: float | None, camera: Any,
                           tag_size_mm: float | None) -> list[TagDetection]:
        """The library on a window around each aruco candidate (``DetectorConfig.candidates``)."""
        s = self._settings
        margin = 8.0 * s.quad_decimate + s.candidate_decimate
        found: list[TagDetection] = []
        for cand in find_candidates(gray, s.candidate_decimate, s.candidate_window_px):
            pts = np.asarray(cand.corners)
            (x0, y0), (x1, y1) = pts.min(axis=0) - margin, pts.max(axis=0) + margin + 1
            for det in self.detect(gray, timestamp, camera, tag_size_mm,
                                   roi=(x0, y0, x1, y1)):
                # windows of one tag's quads overlap: keep one detection per tag
                if not any(d.id == det.id and abs(d.center[0] - det.center[0]) < 1.0
                           and abs(d.center[1] - det.center[1]) < 1.0 for d in found):
                    found.append(det)
        found.sort(key=lambda d: (d.id, d.center[1], d.center[0]))
        return found
