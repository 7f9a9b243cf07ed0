"""Guided capture of chessboard views for ``armsm calibrate camera`` (``armsm record --board``):
of a live camera's frames, keep those where the whole board is seen, still, and either in image
cells no kept view has covered yet (``until_coverage``) or at most once every ``every_s``
seconds; say which cells are still missing; stop when the coverage is complete.

Cells: the same ``grid`` over the image as ``calib.intrinsics.coverage_of`` (column, row; a cell
is covered when a kept view has a detected inner corner in it). Still: the board's corners moved
at most ``still_px`` since the previous frame (a moving board is blurred and its corners lag the
rolling shutter), so the board must be seen in two frames in a row. Pixels, pixel-centre;
seconds of the frames' timestamps.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from calib.intrinsics import as_gray, cells_of, find_corners
from hal.camera import Camera, CameraFrame


@dataclass
class Decision:
    """What ``CoverageGuide.offer`` made of a frame: ``kept``; ``reason`` (one phrase: ``"no
    board"``, ``"moving"``, ``"nothing new"``, ``"too soon"``, ``"new cells"``, ``"interval"``);
    ``new_cells`` the cells it added."""

    kept: bool
    reason: str
    new_cells: set[tuple[int, int]] = field(default_factory=set)


class CoverageGuide:
    """Chooses calibration frames by coverage (see the module docstring). ``target``: the
    fraction of cells that completes the coverage (``complete``)."""

    def __init__(self, board: tuple[int, int], *, grid: tuple[int, int] = (5, 5),
                 until_coverage: bool = True, every_s: float = 0.0, still_px: float = 2.0,
                 target: float = 1.0) -> None:
        if not (until_coverage or every_s > 0):
            raise ValueError("guided capture needs until_coverage or an interval every_s > 0")
        self.board, self.grid = (int(board[0]), int(board[1])), (int(grid[0]), int(grid[1]))
        self.until_coverage, self.every_s = bool(until_coverage), float(every_s)
        self.still_px, self.target = float(still_px), float(target)
        self.covered: set[tuple[int, int]] = set()
        self.kept = 0
        self._previous: np.ndarray | None = None
        self._last_t: float | None = None

    @property
    def missing(self) -> list[tuple[int, int]]:
        """The cells (column, row) no kept view covers, row by row."""
        return [(i, j) for j in range(self.grid[1]) for i in range(self.grid[0])
                if (i, j) not in self.covered]

    @property
    def fraction(self) -> float:
        return len(self.covered) / float(self.grid[0] * self.grid[1])

    @property
    def complete(self) -> bool:
        return self.fraction >= self.target - 1e-12

    def map(self) -> str:
        """The grid as text, one line per row: ``#`` covered, ``.`` missing."""
        return "\n".join("".join("#" if (i, j) in self.covered else "."
                                 for i in range(self.grid[0])) for j in range(self.grid[1]))

    def offer(self, image: np.ndarray, t: float) -> Decision:
        """Look at one frame (grey or BGR, taken at ``t`` s) and decide whether to keep it."""
        gray = as_gray("frame", image)
        corners = find_corners(gray, self.board)
        previous, self._previous = self._previous, corners
        if corners is None:
            return Decision(False, "no board")
        if previous is None or np.abs(corners - previous).max() > self.still_px:
            return Decision(False, "moving")
        size = (gray.shape[1], gray.shape[0])
        new = cells_of(corners, size, self.grid) - self.covered
        soon = (self.every_s > 0 and self._last_t is not None
                and t - self._last_t < self.every_s)
        if self.until_coverage and not new:
            return Decision(False, "nothing new")
        if soon:
            return Decision(False, "too soon")
        self.covered |= new
        self.kept += 1
        self._last_t = t
        self._previous = None  # the next kept view needs two still frames of its own
        return Decision(True, "new cells" if new else "interval", new)


class GuidedCamera(Camera):
    """A camera that passes on only the frames ``guide`` keeps, and ends (``read`` returns
    None) when the source does or, with ``until_coverage``, when the coverage is complete.
    ``on_keep(frame, decision, guide)`` is called for each kept frame (progress)."""

    def __init__(self, source: Camera, guide: CoverageGuide,
                 on_keep: Callable[[CameraFrame, Decision, CoverageGuide], None] | None = None,
                 max_frames: int | None = None) -> None:
        self.source, self.guide, self.on_keep = source, guide, on_keep
        self.max_frames = max_frames
        self.seen = 0

    def read(self) -> CameraFrame | None:
        g = self.guide
        if g.until_coverage and g.complete:
            return None
        while self.max_frames is None or self.seen < self.max_frames:
            frame = self.source.read()
            if frame is None:
                return None
            self.seen += 1
            decision = g.offer(frame.image, frame.timestamp)
            if decision.kept:
                if self.on_keep is not None:
                    self.on_keep(frame, decision, g)
                return frame
        return None

    def close(self) -> None:
        self.source.close()
