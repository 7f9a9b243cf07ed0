"""A memory of the moves whose whole path an arm has checked, so ``move_to`` need not check
the same way again.

A planner checks every move of a plan with ``Arm.check_move(start, target, mode)`` (a straight
line: an inverse-kinematics solution every 0.5 mm) and the arm checks it once more when the move
is started, from the pose its previous motion ends at. That pose is the forward kinematics of
the joints solved for the previous target, so it equals the planner's start only to rounding
(about 1e-13 mm). ``CheckedMoves`` remembers the moves that passed and answers whether a move
is one of them: the same target and mode exactly, and a start within ``tol`` (1e-6 mm and
1e-6 deg by default) of the checked one. Every point of that path then lies within ``tol`` of
the checked path's points: far below the 0.5 mm the line check samples at, so the answer is the
check's own to its resolution (only a path passing within 1e-6 mm of the workspace's edge
could be judged differently).

The memory holds for one kinematic model and jump height (``valid_for``: another one forgets
everything) and keeps the ``size`` most recent moves.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence

Key = tuple[tuple[float, ...], str]


class CheckedMoves:
    """Moves (start, target, mode; poses (x, y, z, r) in mm and degrees, arm frame) whose path
    passed an arm's check; see the module docstring."""

    def __init__(self, size: int = 256, tol: float = 1e-6) -> None:
        self.size = int(size)
        self.tol = float(tol)
        self._moves: OrderedDict[Key, list[tuple[float, ...]]] = OrderedDict()
        self._owner: tuple = ()

    def valid_for(self, *owner: object) -> None:
        """Forget every move unless ``owner`` (e.g. the kinematics object and the jump height)
        is what the memory was filled for."""
        same = len(owner) == len(self._owner) and all(
            a is b or (isinstance(a, (int, float, str)) and a == b)
            for a, b in zip(owner, self._owner, strict=True))
        if not same:
            self._moves.clear()
            self._owner = owner  # held, so an object's identity cannot be reused meanwhile

    def remember(self, start: Sequence[float], target: Sequence[float], mode: str) -> None:
        """Note that the move from ``start`` to ``target`` in ``mode`` passed the check."""
        key = (tuple(float(v) for v in target), mode)
        starts = self._moves.pop(key, [])
        starts.append(tuple(float(v) for v in start))
        self._moves[key] = starts[-8:]
        while len(self._moves) > self.size:
            self._moves.popitem(last=False)

    def covers(self, start: Sequence[float], target: Sequence[float], mode: str) -> bool:
        """True if this move (``start`` within ``tol`` of a remembered one) passed the check."""
        starts = self._moves.get((tuple(float(v) for v in target), mode))
        if not starts:
            return False
        s = tuple(float(v) for v in start)
        return any(all(abs(a - b) <= self.tol for a, b in zip(s, c, strict=True))
                   for c in starts)

    def clear(self) -> None:
        self._moves.clear()

    def __len__(self) -> int:
        return len(self._moves)
