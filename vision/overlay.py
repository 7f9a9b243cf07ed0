"""Drawing for annotated output frames: tags, tracks, depth readings, bricks, a status block.

Every function takes an image (H x W x 3 uint8 BGR, or grey: H x W or H x W x 1 uint8, which is
converted to BGR) and returns a *new* BGR image; the input is never modified, so calls chain:
``draw_text(draw_bricks(draw_tags(frame, tags), bricks), ["ok"])``.

Coordinates are floats in OpenCV's pixel-centre convention (``shared/reference/frames.md``: the
centre of the top-left pixel is (0, 0), u right, v down), in pixels. Lines, circles and arrows are
drawn with sub-pixel precision through OpenCV's ``shift`` parameter (4 fractional bits, 1/16 px);
text has integer positions (``cv2.putText`` has no ``shift``). Points that are not finite are not
drawn. Colours are BGR triples.

Inputs are duck-typed: a tag is anything with ``id``, ``center`` and ``corners`` (a
``vision.detect.TagDetection``, or a dict with those keys such as the renderer's truth); a track
anything with ``id``/``tag_id``, ``center``, ``velocity`` (px/s) and ``is_stationary()``
(``vision.tracks.TagTrack``); a brick anything with ``color``, ``center``, ``box`` and
``angle_deg`` (``vision.bricks.BrickDetection``); a depth reading anything with ``mm`` and
``valid`` (``vision.depth.DepthReading``), or None.

Pure: numpy in, numpy out; no file I/O, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import cv2
import numpy as np

Color = tuple[int, int, int]

_SHIFT = 4
_ONE = 1 << _SHIFT
_LIMIT = 1e6  # px; keeps fixed-point coordinates far from int32 overflow
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_AA = cv2.LINE_AA

GREEN: Color = (0, 200, 0)
RED: Color = (0, 0, 255)
ORANGE: Color = (0, 140, 255)
YELLOW: Color = (0, 255, 255)
WHITE: Color = (255, 255, 255)
BLACK: Color = (0, 0, 0)
#: Outline colours of bricks by colour name (others: yellow).
BRICK_DRAW_COLORS: dict[str, Color] = {"red": RED, "white": WHITE, "black": BLACK,
                                       "green": GREEN, "blue": (255, 0, 0), "yellow": YELLOW}


def _canvas(img: Any) -> np.ndarray:
    """A BGR uint8 copy of ``img`` (grey converted); ValueError naming the problem otherwise."""
    if not isinstance(img, np.ndarray):
        raise ValueError(f"image must be a numpy array, got {type(img).__name__}")
    if img.dtype != np.uint8:
        raise ValueError(f"image must be uint8, got dtype {img.dtype}")
    if img.size == 0:
        raise ValueError(f"image is empty (shape {img.shape})")
    if img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 1):
        return cv2.cvtColor(np.ascontiguousarray(img.reshape(img.shape[:2])),
                            cv2.COLOR_GRAY2BGR)
    if img.ndim == 3 and img.shape[2] == 3:
        return np.ascontiguousarray(img).copy()
    raise ValueError(f"image must be grey (H, W) / (H, W, 1) or BGR (H, W, 3), got shape "
                     f"{img.shape}")


def _field(obj: Any, *names: str) -> Any:
    for name in names:
        if isinstance(obj, dict) and name in obj:
            return obj[name]
        if hasattr(obj, name):
            return getattr(obj, name)
    raise ValueError(f"{type(obj).__name__} has none of {', '.join(names)}")


def _xy(p: Any) -> np.ndarray | None:
    """A finite (u, v) float pair, or None."""
    a = np.asarray(p, dtype=float).reshape(-1)
    if a.shape != (2,) or not np.all(np.isfinite(a)):
        return None
    return np.clip(a, -_LIMIT, _LIMIT)


def _fix(p: np.ndarray) -> tuple[int, int]:
    """Fixed-point (shift = 4) pixel-centre coordinates for cv2 drawing calls."""
    return int(round(p[0] * _ONE)), int(round(p[1] * _ONE))


def _line(img: np.ndarray, a: np.ndarray, b: np.ndarray, color: Color, thickness: int = 1
          ) -> None:
    cv2.line(img, _fix(a), _fix(b), color, thickness, _AA, _SHIFT)


def _circle(img: np.ndarray, c: np.ndarray, radius: float, color: Color,
            thickness: int = 1) -> None:
    cv2.circle(img, _fix(c), int(round(radius * _ONE)), color, thickness, _AA, _SHIFT)


def _cross(img: np.ndarray, c: np.ndarray, half: float, color: Color, thickness: int = 1
           ) -> None:
    _line(img, c - (half, 0), c + (half, 0), color, thickness)
    _line(img, c - (0, half), c + (0, half), color, thickness)


def _label(img: np.ndarray, text: str, org: np.ndarray, color: Color, scale: float = 0.4
           ) -> None:
    """Text on a contrasting filled box, its baseline starting at ``org`` (whole pixels)."""
    o = (int(round(org[0])), int(round(org[1])))
    (w, h), base = cv2.getTextSize(text, _FONT, scale, 1)
    dark = 0.114 * color[0] + 0.587 * color[1] + 0.299 * color[2] < 80
    cv2.rectangle(img, (o[0] - 1, o[1] - h - 2), (o[0] + w + 1, o[1] + base - 1),
                  (220, 220, 220) if dark else (40, 40, 40), cv2.FILLED)
    cv2.putText(img, text, o, _FONT, scale, color, 1, _AA)


def draw_tags(img: np.ndarray, detections: Iterable[Any], color: Color = GREEN,
              thickness: int = 1) -> np.ndarray:
    """Tag outlines joined in corner order (AprilTag order: corner 0 is the bottom-left of the
    upright tag), corner 0 marked by a filled red dot, corner 1 by a small ring (so the order
    shows), the centre by a cross and the id as text next to it. Pixels, pixel-centre."""
    out = _canvas(img)
    for det in detections:
        corners = np.asarray(_field(det, "corners"), dtype=float).reshape(-1, 2)
        if corners.shape[0] < 2 or not np.all(np.isfinite(corners)):
            continue
        corners = np.clip(corners, -_LIMIT, _LIMIT)
        pts = np.array([_fix(p) for p in corners], np.int32).reshape(-1, 1, 2)
        cv2.polylines(out, [pts], True, color, thickness, _AA, _SHIFT)
        _circle(out, corners[0], 3.0, RED, -1)
        _circle(out, corners[1], 2.5, RED, 1)
        c = _xy(_field(det, "center"))
        if c is None:
            continue
        _cross(out, c, 4.0, color, thickness)
        _label(out, f"id {_field(det, 'id', 'tag_id')}", c + (6.0, -6.0), color)
    return out


def draw_tracks(img: np.ndarray, tracks: Iterable[Any], arrow_s: float = 0.5,
                moving_color: Color = ORANGE, still_color: Color = GREEN) -> np.ndarray:
    """Track centres (ring), velocity arrows (the displacement over ``arrow_s`` seconds at the
    track's velocity, px/s) and a label ``id S`` (stationary, ``is_stationary()`` true: drawn in
    ``still_color``) or ``id <speed> px/s`` (moving, ``moving_color``)."""
    out = _canvas(img)
    for tr in tracks:
        c = _xy(_field(tr, "center"))
        if c is None:
            continue
        vel = _xy(_field(tr, "velocity"))
        still = _field(tr, "is_stationary")
        still = bool(still() if callable(still) else still)
        col = still_color if still else moving_color
        _circle(out, c, 5.0, col, 2)
        if vel is not None and not still:
            tip = np.clip(c + vel * arrow_s, -_LIMIT, _LIMIT)
            if np.hypot(*(tip - c)) >= 1.0:
                cv2.arrowedLine(out, _fix(c), _fix(tip), col, 2, _AA, _SHIFT, 0.25)
        speed = 0.0 if vel is None else math.hypot(*vel)
        text = f"{_field(tr, 'id', 'tag_id')} " + ("S" if still else f"{speed:.0f} px/s")
        _label(out, text, c + (8.0, 16.0), col)
    return out


def draw_depth(img: np.ndarray, uv: Sequence[float], reading: Any,
               color: Color = YELLOW) -> np.ndarray:
    """A cross at ``uv`` (px) and the reading's depth as ``"<mm> mm"``, or ``"no depth"`` when
    ``reading`` is None or not valid (drawn in red)."""
    out = _canvas(img)
    p = _xy(uv)
    if p is None:
        return out
    mm = None if reading is None else _field(reading, "mm")
    valid = reading is not None and bool(_field(reading, "valid")) and mm is not None
    col = color if valid else RED
    _cross(out, p, 6.0, col, 1)
    _label(out, f"{float(mm):.0f} mm" if valid else "no depth", p + (8.0, -8.0), col)
    return out


def draw_bricks(img: np.ndarray, bricks: Iterable[Any], thickness: int = 2) -> np.ndarray:
    """Brick boxes (outline in the brick's colour, ``BRICK_DRAW_COLORS``, yellow otherwise), a
    line from the centre along the long side (the brick's ``angle_deg``), a centre dot and a
    label ``<colour> <angle> deg``; a truncated brick's label ends in ``*``."""
    out = _canvas(img)
    for b in bricks:
        box = np.asarray(_field(b, "box"), dtype=float).reshape(-1, 2)
        c = _xy(_field(b, "center"))
        if box.shape[0] < 2 or not np.all(np.isfinite(box)) or c is None:
            continue
        name = str(_field(b, "color"))
        col = BRICK_DRAW_COLORS.get(name, YELLOW)
        pts = np.array([_fix(p) for p in np.clip(box, -_LIMIT, _LIMIT)], np.int32)
        cv2.polylines(out, [pts.reshape(-1, 1, 2)], True, col, thickness, _AA, _SHIFT)
        angle = float(_field(b, "angle_deg"))
        half = 0.5 * float(np.hypot(*(box[1] - box[0]))) if box.shape[0] >= 2 else 10.0
        a = math.radians(angle)
        _line(out, c, c + half * np.array([math.cos(a), math.sin(a)]), YELLOW, 1)
        _circle(out, c, 2.0, YELLOW, -1)
        star = "*" if bool(getattr(b, "truncated", False)) else ""
        _label(out, f"{name} {angle:.0f} deg{star}", box.min(axis=0) + (0.0, -4.0), col)
    return out


def draw_text(img: np.ndarray, lines: Sequence[str] | str, color: Color = WHITE,
              scale: float = 0.5) -> np.ndarray:
    """A status block in the top-left corner: the lines of text on a darkened box."""
    out = _canvas(img)
    lines = [lines] if isinstance(lines, str) else [str(s) for s in lines]
    if not lines:
        return out
    sizes = [cv2.getTextSize(s, _FONT, scale, 1) for s in lines]
    line_h = max(h + base for (_, h), base in sizes) + 4
    width = max(w for (w, _), _ in sizes) + 12
    height = line_h * len(lines) + 8
    h_img, w_img = out.shape[:2]
    x1, y1 = min(width, w_img), min(height, h_img)
    out[:y1, :x1] = (out[:y1, :x1].astype(np.uint16) * 2 // 5).astype(np.uint8)
    for i, s in enumerate(lines):
        cv2.putText(out, s, (6, 4 + line_h * (i + 1) - 4), _FONT, scale, color, 1, _AA)
    return out
