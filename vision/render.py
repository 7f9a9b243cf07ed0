"""A scene renderer: AprilTags and bricks on a table, seen through a pinhole camera with lens
distortion, with blur, noise, lighting change and motion, and the exact ground truth.

Pure: numpy arrays and dataclasses in, an image and a truth dict out; no file I/O.

Frames and units (``shared/reference/frames.md``): the world is the arm frame in millimetres
(x forward, y left, z up); the table is the plane ``z = table_z_mm``. A camera pose is given as
``R_wc`` (the camera's axes in world coordinates, columns x right, y down, z optical axis) and
``t_wc`` (the camera centre in world mm); ``look_at`` builds one. Images use OpenCV's
pixel-centre convention.

How a pixel is rendered: each (super-)sample's viewing ray is found by undistorting the pixel
(iteratively, to 1e-10 in normalised coordinates), and intersected with the table plane, every
brick (an oriented box standing on the table) and every tag (a horizontal square at its own
height, white border included); the nearest hit gives the colour. Ground truth is the projection
of the same 3-D points with ``cv2.projectPoints`` through the same model, so the image and the
truth agree to the supersampling's precision.

Tag frame (``vision.tags``, shared with the table calibration): a tag lying face up has its +x
axis at ``yaw_deg`` from the world's +x axis (counter-clockwise seen from above) and its +y axis
(bottom → top of the printed tag) 90° further; corners in AprilTag order are bottom-left,
bottom-right, top-right, top-left. ``size_mm`` is the edge of the black square (8 of the 10
cells).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from functools import lru_cache

import cv2
import numpy as np

from vision.tag36h11 import BLACK_CELLS, TOTAL_CELLS, tag_bitmap
from vision.tags import tag_corners

#: BGR colours of the seed's bricks (red, white, black) and of the table.
BRICK_COLORS: dict[str, tuple[int, int, int]] = {
    "red": (40, 40, 200),
    "white": (235, 235, 235),
    "black": (30, 30, 30),
    "green": (60, 170, 60),
    "blue": (200, 90, 40),
    "yellow": (40, 210, 230),
}
TABLE_BGR = (150, 160, 170)
TAG_WHITE, TAG_BLACK = 235.0, 25.0


# ---------------------------------------------------------------------------------------------
# Camera
# ---------------------------------------------------------------------------------------------
def look_at(eye_mm: Sequence[float], target_mm: Sequence[float],
            up: Sequence[float] = (1.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Camera pose (R_wc, t_wc) for a camera at ``eye_mm`` looking at ``target_mm``.

    ``up`` is the world direction that should appear towards the top of the image (default the
    arm's +x: looking straight down, +x is up in the image and +y to the left).
    """
    eye, target = np.asarray(eye_mm, float), np.asarray(target_mm, float)
    z = target - eye
    if np.linalg.norm(z) < 1e-9:
        raise ValueError("camera eye and target coincide")
    z /= np.linalg.norm(z)
    up_v = np.asarray(up, float)
    x = np.cross(z, up_v)  # image right; image down (y = z x x) then points away from ``up``
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("the 'up' direction is parallel to the viewing direction")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z]), eye


def overhead_pose(center_mm: Sequence[float], height_mm: float, tilt_deg: float = 0.0,
                  tilt_axis_deg: float = 0.0, roll_deg: float = 0.0
                  ) -> tuple[np.ndarray, np.ndarray]:
    """A camera ``height_mm`` above ``center_mm`` (on the table), tilted by ``tilt_deg`` away from
    straight down (towards azimuth ``tilt_axis_deg`` from +x), still aimed at ``center_mm``, and
    rolled about its optical axis by ``roll_deg``. Used for the tilt benchmarks."""
    c = np.asarray(center_mm, float)
    t, a = math.radians(tilt_deg), math.radians(tilt_axis_deg)
    eye = c + height_mm * np.array([math.sin(t) * math.cos(a), math.sin(t) * math.sin(a),
                                    math.cos(t)])
    r_wc, t_wc = look_at(eye, c, up=(math.cos(a + math.pi), math.sin(a + math.pi), 0.0)
                         if tilt_deg else (1.0, 0.0, 0.0))
    if roll_deg:
        cr, sr = math.cos(math.radians(roll_deg)), math.sin(math.radians(roll_deg))
        r_wc = r_wc @ np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1.0]])
    return r_wc, t_wc


@dataclass
class PinholeCamera:
    """Intrinsics (pixels, pixel-centre principal point), OpenCV distortion k1 k2 p1 p2 k3, image
    size, and pose (``R_wc``: camera axes in world coordinates; ``t_wc``: centre, world mm).
    The default pose looks straight down at the origin from 500 mm. ``distortion_model``
    ``"equidistant"`` makes ``dist`` the fisheye (Kannala-Brandt) k1..k4 of ``cv2.fisheye``."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    dist: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    R_wc: np.ndarray = field(default_factory=lambda: np.diag([1.0, -1.0, -1.0]))
    t_wc: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 500.0]))
    distortion_model: str = "plumb_bob"

    def __post_init__(self) -> None:
        if self.distortion_model not in ("plumb_bob", "rational_polynomial", "equidistant"):
            raise ValueError(f"distortion_model {self.distortion_model!r} is not plumb_bob, "
                             "rational_polynomial or equidistant")
        if self.distortion_model == "equidistant" and len(self.dist) != 4:
            raise ValueError("the equidistant (fisheye) model takes 4 coefficients k1..k4")
        self.R_wc = np.asarray(self.R_wc, float)
        self.t_wc = np.asarray(self.t_wc, float)
        if not np.allclose(self.R_wc @ self.R_wc.T, np.eye(3), atol=1e-6):
            raise ValueError("R_wc must be a rotation matrix (use look_at or overhead_pose)")
        if self.width <= 0 or self.height <= 0 or self.fx <= 0 or self.fy <= 0:
            raise ValueError("image size and focal lengths must be positive")

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the textbook name
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def with_pose(self, r_wc: np.ndarray, t_wc: np.ndarray) -> PinholeCamera:
        return replace(self, R_wc=np.asarray(r_wc, float), t_wc=np.asarray(t_wc, float))

    def to_camera(self, points_w: np.ndarray) -> np.ndarray:
        """World points (N x 3, mm) in the camera frame (mm)."""
        return (np.asarray(points_w, float) - self.t_wc) @ self.R_wc

    def project(self, points_w: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N x 2, pixel-centre) of world points (N x 3, mm), distortion
        included. Points behind the camera come out as NaN."""
        pc = self.to_camera(np.atleast_2d(points_w))
        if self.distortion_model == "equidistant":
            uv, _ = cv2.fisheye.projectPoints(pc.reshape(-1, 1, 3), np.zeros((1, 1, 3)),
                                              np.zeros((1, 1, 3)), self.K,
                                              np.asarray(self.dist, float))
        else:
            uv, _ = cv2.projectPoints(pc.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.K,
                                      np.asarray(self.dist, float))
        uv = uv.reshape(-1, 2)
        uv[pc[:, 2] <= 1e-9] = np.nan
        return uv


@lru_cache(maxsize=8)
def _rays_cached(fx: float, fy: float, cx: float, cy: float, w: int, h: int, dist: tuple,
                 s: int, fisheye: bool = False) -> np.ndarray:
    """Unit viewing rays in the camera frame for an s x s supersampled image ((h*s) x (w*s) x 3)."""
    off = (np.arange(s) + 0.5) / s - 0.5
    us = (np.arange(w)[:, None] + off[None, :]).ravel()
    vs = (np.arange(h)[:, None] + off[None, :]).ravel()
    uu, vv = np.meshgrid(us, vs)
    pts = np.stack([uu.ravel(), vv.ravel()], axis=1).reshape(-1, 1, 2)
    k = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    if any(dist) and fisheye:
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 60, 1e-10)
        xy = cv2.fisheye.undistortPoints(pts, k, np.asarray(dist, float), None, None, None,
                                         crit).reshape(-1, 2)
    elif any(dist):
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 60, 1e-10)
        dc = np.asarray(dist, float)
        if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4.x
            xy = cv2.undistortPointsIter(pts, k, dc, None, None, crit)
        else:  # OpenCV 5: undistortPoints takes the criteria
            xy = cv2.undistortPoints(pts, k, dc, R=None, P=None, criteria=crit)
        xy = xy.reshape(-1, 2)
    else:
        xy = np.stack([(pts[:, 0, 0] - cx) / fx, (pts[:, 0, 1] - cy) / fy], axis=1)
    rays = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    out = rays.reshape(h * s, w * s, 3)
    out.setflags(write=False)
    return out


def camera_rays(camera: PinholeCamera, supersample: int = 1) -> np.ndarray:
    """Unit viewing rays in the camera frame (x right, y down, z optical axis) of every
    (super-)sample of ``camera``'s image: an (H*s) x (W*s) x 3 array for ``s = supersample``,
    sample (i, j) at pixel ((j + 0.5) / s - 0.5, (i + 0.5) / s - 0.5) in the pixel-centre
    convention, undistorted iteratively to 1e-10 in normalised coordinates. Cached per camera
    model (intrinsics, size, distortion) and read-only: copy it to change it."""
    return _rays_cached(float(camera.fx), float(camera.fy), float(camera.cx), float(camera.cy),
                        int(camera.width), int(camera.height),
                        tuple(float(v) for v in camera.dist), int(supersample),
                        camera.distortion_model == "equidistant")


# ---------------------------------------------------------------------------------------------
# Scene
# ---------------------------------------------------------------------------------------------
@dataclass
class Tag:
    """A tag lying face up at (x_mm, y_mm), height z_mm (None: on the table), yaw in degrees,
    black-square edge ``size_mm``; ``velocity_mm_s`` (vx, vy) moves it with scene time."""

    id: int
    x_mm: float
    y_mm: float
    yaw_deg: float = 0.0
    size_mm: float = 30.0
    z_mm: float | None = None
    velocity_mm_s: tuple[float, float] = (0.0, 0.0)


@dataclass
class Brick:
    """An oriented box standing on the table: centre (x_mm, y_mm), footprint length x width
    (length along its yaw direction), height, colour name (``BRICK_COLORS``) or a BGR triple;
    ``velocity_mm_s`` moves it with scene time."""

    color: str
    x_mm: float
    y_mm: float
    yaw_deg: float = 0.0
    length_mm: float = 30.0
    width_mm: float = 15.0
    height_mm: float = 15.0
    bgr: tuple[int, int, int] | None = None
    velocity_mm_s: tuple[float, float] = (0.0, 0.0)

    def color_bgr(self) -> tuple[int, int, int]:
        if self.bgr is not None:
            return self.bgr
        try:
            return BRICK_COLORS[self.color]
        except KeyError:
            raise ValueError(f"unknown brick colour {self.color!r}; give bgr=(b, g, r)") from None


@dataclass
class Scene:
    """Tags and bricks on a table plane at ``table_z_mm``; light from ``light_dir`` (world)."""

    tags: list[Tag] = field(default_factory=list)
    bricks: list[Brick] = field(default_factory=list)
    table_z_mm: float = 0.0
    table_bgr: tuple[int, int, int] = TABLE_BGR
    light_dir: tuple[float, float, float] = (0.3, 0.2, 1.0)

    def at(self, t: float) -> Scene:
        """The scene ``t`` seconds later: every tag and brick moved by its velocity."""
        def moved(o):
            return replace(o, x_mm=o.x_mm + o.velocity_mm_s[0] * t,
                           y_mm=o.y_mm + o.velocity_mm_s[1] * t)

        return replace(self, tags=[moved(g) for g in self.tags],
                       bricks=[moved(b) for b in self.bricks])


@dataclass
class Effects:
    """Image degradations: lighting ``gain`` and ``offset`` (grey levels), a horizontal lighting
    ``gradient`` (fraction of gain from left to right edge), Gaussian ``blur_sigma_px``, linear
    ``motion_px`` (dx, dy smear), Gaussian ``noise_sigma`` (grey levels), ``depth_holes`` (fraction
    of depth pixels set to 0) and ``depth_noise_mm``."""

    gain: float = 1.0
    offset: float = 0.0
    gradient: float = 0.0
    blur_sigma_px: float = 0.0
    motion_px: tuple[float, float] = (0.0, 0.0)
    noise_sigma: float = 0.0
    depth_holes: float = 0.0
    depth_noise_mm: float = 0.0


def tag_corners_world(tag: Tag, table_z_mm: float = 0.0) -> np.ndarray:
    """World corners (4 x 3, mm) of the tag's black square in AprilTag order (``vision.tags``);
    a tag without its own height lies on the table at ``table_z_mm``."""
    z = table_z_mm if tag.z_mm is None else tag.z_mm
    return tag_corners(tag.x_mm, tag.y_mm, tag.yaw_deg, tag.size_mm, z)


def brick_top_corners_world(b: Brick, table_z_mm: float = 0.0) -> np.ndarray:
    """World corners (4 x 3, mm) of a brick's top face, counter-clockwise from above."""
    c, s = math.cos(math.radians(b.yaw_deg)), math.sin(math.radians(b.yaw_deg))
    ex, ey = np.array([c, s, 0.0]), np.array([-s, c, 0.0])
    ctr = np.array([b.x_mm, b.y_mm, table_z_mm + b.height_mm])
    a, w = b.length_mm / 2, b.width_mm / 2
    return np.array([ctr - a * ex - w * ey, ctr + a * ex - w * ey, ctr + a * ex + w * ey,
                     ctr - a * ex + w * ey])


# ---------------------------------------------------------------------------------------------
# Rendering
# ---------------------------------------------------------------------------------------------
def _hit_table(o: np.ndarray, d: np.ndarray, z: float) -> np.ndarray:
    dz = d[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (z - o[2]) / dz
    t[~(t > 0)] = np.inf
    return t


def _hit_box(o: np.ndarray, d: np.ndarray, b: Brick, table_z: float
             ) -> tuple[np.ndarray, np.ndarray]:
    """Ray-box intersection (slab method in the box frame): distance and entering face
    (0/1: -x/+x, 2/3: -y/+y, 4/5: -z/+z of the box; a ray moving along +axis enters by -axis)."""
    c, s = math.cos(math.radians(b.yaw_deg)), math.sin(math.radians(b.yaw_deg))
    rot = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1.0]])  # world -> box
    ob = rot @ (o - np.array([b.x_mm, b.y_mm, table_z]))
    db = d @ rot.T
    lo = np.array([-b.length_mm / 2, -b.width_mm / 2, 0.0])
    hi = np.array([b.length_mm / 2, b.width_mm / 2, b.height_mm])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - ob) / db
        t2 = (hi - ob) / db
    tmin = np.nan_to_num(np.minimum(t1, t2), nan=-np.inf)
    tmax = np.nan_to_num(np.maximum(t1, t2), nan=np.inf)
    t_near = tmin.max(axis=-1)
    t_far = tmax.min(axis=-1)
    axis = tmin.argmax(axis=-1)
    t = np.where((t_near <= t_far) & (t_near > 0), t_near, np.inf)
    moving_neg = np.take_along_axis(db, axis[..., None], axis=-1)[..., 0] < 0
    return t, axis * 2 + moving_neg.astype(int)


def _brick_corners_world(b: Brick, table_z: float) -> np.ndarray:
    top = brick_top_corners_world(b, table_z)
    bottom = top.copy()
    bottom[:, 2] = table_z
    return np.vstack([top, bottom])


def _tag_outer_world(g: Tag, table_z: float) -> np.ndarray:
    """Corners of the whole tag bitmap (white ring included)."""
    big = replace(g, size_mm=g.size_mm * TOTAL_CELLS / BLACK_CELLS)
    return tag_corners_world(big, table_z)


def _window(camera: PinholeCamera, corners_w: np.ndarray, s: int) -> tuple[int, ...] | None:
    """Supersampled pixel window (x0, y0, x1, y1) that holds an object, or None if off-image.

    The object's corners are projected and their box padded (distortion bends straight edges);
    an object partly behind the camera gets the whole image."""
    w, h = camera.width * s, camera.height * s
    uv = camera.project(corners_w)
    if not np.all(np.isfinite(uv)):
        return 0, 0, w, h
    uv = (uv + 0.5) * s
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    pad = 0.08 * float(np.max(hi - lo)) + 4 * s
    x0, y0 = int(max(0, math.floor(lo[0] - pad))), int(max(0, math.floor(lo[1] - pad)))
    x1, y1 = int(min(w, math.ceil(hi[0] + pad))), int(min(h, math.ceil(hi[1] + pad)))
    if x0 >= x1 or y0 >= y1:
        return None
    return x0, y0, x1, y1


def _box_normals(b: Brick) -> np.ndarray:
    """World normals of the faces in ``_hit_box``'s order."""
    c, s = math.cos(math.radians(b.yaw_deg)), math.sin(math.radians(b.yaw_deg))
    return np.array([[-c, -s, 0], [c, s, 0], [s, -c, 0], [-s, c, 0], [0, 0, -1], [0, 0, 1.0]])


def render(scene: Scene, camera: PinholeCamera, effects: Effects | None = None, *,
           supersample: int = 2, rng: np.random.Generator | None = None,
           depth: bool = False) -> tuple[np.ndarray, dict, np.ndarray | None]:
    """Render ``scene`` through ``camera``.

    Returns ``(image, truth, depth)``: a BGR uint8 image, the ground truth (see ``truth_for``),
    and with ``depth=True`` a uint16 depth image in mm along the optical axis (0 = no
    measurement), else None.
    """
    eff = effects or Effects()
    s = int(supersample)
    if s < 1:
        raise ValueError("supersample must be >= 1")
    rays_c = camera_rays(camera, s)
    d = (rays_c @ camera.R_wc.T).astype(np.float64)  # world directions
    o = camera.t_wc
    tz = scene.table_z_mm
    light = np.asarray(scene.light_dir, float)
    light /= np.linalg.norm(light)

    best = _hit_table(o, d, tz)
    img = np.empty(best.shape + (3,), np.float32)
    img[:] = np.asarray(scene.table_bgr, np.float32) * (0.55 + 0.45 * light[2])

    for b in scene.bricks:
        win = _window(camera, _brick_corners_world(b, tz), s)
        if win is None:
            continue
        sl = (slice(win[1], win[3]), slice(win[0], win[2]))
        t, face = _hit_box(o, d[sl], b, tz)
        m = t < best[sl]
        if not m.any():
            continue
        shade = 0.55 + 0.45 * np.clip(_box_normals(b) @ light, 0, 1)
        col = np.asarray(b.color_bgr(), float)
        img[sl][m] = col[None, :] * shade[face[m]][:, None]
        best[sl][m] = t[m]

    bitmaps = {}
    for g in scene.tags:
        z = tz if g.z_mm is None else g.z_mm
        outer = _tag_outer_world(g, tz)
        win = _window(camera, outer, s)
        if win is None:
            continue
        sl = (slice(win[1], win[3]), slice(win[0], win[2]))
        t = _hit_table(o, d[sl], z)
        p = o + d[sl] * t[..., None]
        cc, sn = math.cos(math.radians(g.yaw_deg)), math.sin(math.radians(g.yaw_deg))
        rel = p[..., :2] - np.array([g.x_mm, g.y_mm])
        cell = g.size_mm / BLACK_CELLS
        a = (rel @ np.array([cc, sn])) / cell  # along tag +x, in cells from the centre
        bb = (rel @ np.array([-sn, cc])) / cell  # along tag +y (up)
        half = TOTAL_CELLS / 2
        m = (t < best[sl] + 1e-6) & (np.abs(a) < half) & (np.abs(bb) < half)
        if not m.any():
            continue
        if g.id not in bitmaps:
            bitmaps[g.id] = tag_bitmap(g.id)
        col = np.clip(np.floor(a[m] + half).astype(int), 0, TOTAL_CELLS - 1)
        row = np.clip(np.floor(half - bb[m]).astype(int), 0, TOTAL_CELLS - 1)
        val = np.where(bitmaps[g.id][row, col] > 0, TAG_WHITE, TAG_BLACK)
        img[sl][m] = (val * (0.55 + 0.45 * light[2]))[:, None]
        best[sl][m] = t[m]

    h, w = camera.height, camera.width
    if s > 1:
        img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    rng = rng or np.random.default_rng(0)
    img = img * eff.gain + eff.offset
    if eff.gradient:
        img *= (1.0 + eff.gradient * (np.linspace(-0.5, 0.5, w)))[None, :, None]
    if eff.blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), eff.blur_sigma_px)
    if any(eff.motion_px):
        img = _motion_blur(img, eff.motion_px)
    if eff.noise_sigma > 0:
        img = img + rng.normal(0.0, eff.noise_sigma, img.shape)
    image = np.clip(np.rint(img), 0, 255).astype(np.uint8)

    depth_img = None
    if depth:
        zc = (best * rays_c[..., 2])  # distance along the optical axis
        if s > 1:
            zc = zc[s // 2::s, s // 2::s]
        zc = np.where(np.isfinite(zc), zc, 0.0)
        if eff.depth_noise_mm > 0:
            zc = zc + rng.normal(0.0, eff.depth_noise_mm, zc.shape) * (zc > 0)
        if eff.depth_holes > 0:
            zc[rng.random(zc.shape) < eff.depth_holes] = 0
        depth_img = np.clip(np.rint(zc), 0, 65535).astype(np.uint16)
    return image, truth_for(scene, camera), depth_img


def _motion_blur(img: np.ndarray, motion: tuple[float, float]) -> np.ndarray:
    dx, dy = motion
    n = int(math.ceil(max(abs(dx), abs(dy)))) * 2 + 1
    k = np.zeros((n, n), np.float32)
    c = n // 2
    steps = max(2, n * 2)
    for i in range(steps):
        f = i / (steps - 1) - 0.5
        k[int(round(c + f * dy)), int(round(c + f * dx))] += 1
    return cv2.filter2D(img, -1, k / k.sum())


def truth_for(scene: Scene, camera: PinholeCamera) -> dict:
    """Exact ground truth of a scene through a camera (JSON-serialisable).

    ``tags``: id, ``corners`` (4 x [u, v], AprilTag order, pixel-centre), ``center`` (projection
    of the tag's 3-D centre), ``world`` [x, y, z] mm, ``yaw_deg``, ``size_mm``, ``visible`` (all
    corners inside the image, in front of the camera). ``bricks``: colour, ``world`` (top centre),
    ``top_corners`` (px), ``center`` (px of the top centre), ``yaw_deg``, ``height_mm``.
    ``camera``: intrinsics, distortion and pose.
    """
    tags, bricks = [], []
    for g in scene.tags:
        corners_w = tag_corners_world(g, scene.table_z_mm)
        ctr_w = corners_w.mean(axis=0)
        px = camera.project(np.vstack([corners_w, ctr_w]))
        ok = bool(np.all(np.isfinite(px)) and np.all(px[:, 0] > -0.5)
                  and np.all(px[:, 0] < camera.width - 0.5) and np.all(px[:, 1] > -0.5)
                  and np.all(px[:, 1] < camera.height - 0.5))
        tags.append({"id": g.id, "corners": px[:4].tolist(), "center": px[4].tolist(),
                     "world": ctr_w.tolist(), "yaw_deg": g.yaw_deg, "size_mm": g.size_mm,
                     "visible": ok})
    for b in scene.bricks:
        top = brick_top_corners_world(b, scene.table_z_mm)
        ctr = top.mean(axis=0)
        px = camera.project(np.vstack([top, ctr]))
        bricks.append({"color": b.color, "world": ctr.tolist(), "top_corners": px[:4].tolist(),
                       "center": px[4].tolist(), "yaw_deg": b.yaw_deg,
                       "height_mm": b.height_mm})
    return {
        "tags": tags,
        "bricks": bricks,
        "camera": {"fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy,
                   "width": camera.width, "height": camera.height, "dist": list(camera.dist),
                   "distortion_model": camera.distortion_model,
                   "R_wc": camera.R_wc.tolist(), "t_wc": camera.t_wc.tolist()},
        "table_z_mm": scene.table_z_mm,
    }


# ---------------------------------------------------------------------------------------------
# Scenes as plain data (the ``sim://`` camera reads them from YAML)
# ---------------------------------------------------------------------------------------------
def _pick(doc: dict, cls: type, what: str) -> dict:
    allowed = set(cls.__dataclass_fields__)
    unknown = set(doc) - allowed
    if unknown:
        raise ValueError(f"{what}: unknown key(s) {', '.join(sorted(unknown))} "
                         f"(allowed: {', '.join(sorted(allowed))})")
    return doc


def camera_from_dict(doc: dict) -> PinholeCamera:
    """A camera from ``{fx, fy, cx, cy, width, height, dist?, distortion_model?, pose?}``
    (``distortion_model``: plumb_bob, rational_polynomial or equidistant); ``pose`` is
    ``{look_at: {eye, target, up?}}`` or ``{overhead: {center, height, tilt_deg?,
    tilt_axis_deg?, roll_deg?}}`` (mm, degrees)."""
    doc = dict(doc)
    pose = doc.pop("pose", None)
    for key in ("fx", "fy", "cx", "cy", "width", "height"):
        if key not in doc:
            raise ValueError(f"camera: missing {key!r}")
    cam = PinholeCamera(float(doc.pop("fx")), float(doc.pop("fy")), float(doc.pop("cx")),
                        float(doc.pop("cy")), int(doc.pop("width")), int(doc.pop("height")),
                        tuple(float(v) for v in doc.pop("dist", (0, 0, 0, 0, 0))),
                        distortion_model=str(doc.pop("distortion_model", "plumb_bob")))
    if doc:
        raise ValueError(f"camera: unknown key(s) {', '.join(sorted(doc))}")
    if pose is None:
        return cam
    if "look_at" in pose:
        la = pose["look_at"]
        return cam.with_pose(*look_at(la["eye"], la["target"], la.get("up", (1.0, 0.0, 0.0))))
    if "overhead" in pose:
        ov = pose["overhead"]
        return cam.with_pose(*overhead_pose(ov["center"], float(ov["height"]),
                                            float(ov.get("tilt_deg", 0.0)),
                                            float(ov.get("tilt_axis_deg", 0.0)),
                                            float(ov.get("roll_deg", 0.0))))
    raise ValueError("camera.pose must hold 'look_at' or 'overhead'")


def scene_from_dict(doc: dict) -> Scene:
    """A scene from ``{table_z_mm?, table_bgr?, light_dir?, tags: [...], bricks: [...]}``; tag and
    brick items use the field names of ``Tag`` and ``Brick``."""
    tags = []
    for i, t in enumerate(doc.get("tags", []) or []):
        t = _pick(dict(t), Tag, f"tags[{i}]")
        if "velocity_mm_s" in t:
            t["velocity_mm_s"] = tuple(float(v) for v in t["velocity_mm_s"])
        tags.append(Tag(**t))
    bricks = []
    for i, b in enumerate(doc.get("bricks", []) or []):
        b = _pick(dict(b), Brick, f"bricks[{i}]")
        if "velocity_mm_s" in b:
            b["velocity_mm_s"] = tuple(float(v) for v in b["velocity_mm_s"])
        if "bgr" in b:
            b["bgr"] = tuple(int(v) for v in b["bgr"])
        brick = Brick(**b)
        brick.color_bgr()  # an unknown colour name fails here, not mid-render
        bricks.append(brick)
    kw = {}
    if "table_z_mm" in doc:
        kw["table_z_mm"] = float(doc["table_z_mm"])
    if "table_bgr" in doc:
        kw["table_bgr"] = tuple(int(v) for v in doc["table_bgr"])
    if "light_dir" in doc:
        kw["light_dir"] = tuple(float(v) for v in doc["light_dir"])
    return Scene(tags=tags, bricks=bricks, **kw)


def effects_from_dict(doc: dict | None) -> Effects:
    """``Effects`` from a dict of its field names."""
    doc = _pick(dict(doc or {}), Effects, "effects")
    if "motion_px" in doc:
        doc["motion_px"] = tuple(float(v) for v in doc["motion_px"])
    return Effects(**doc)
