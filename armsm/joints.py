"""The arm's joint read-backs over the last moments, to know where the arm was when a camera
frame was exposed (``armsm.track``).

The track machine reads the joints back (``arm.joints()``; the commanded ones lag the arm by
the servos' motion time) once a frame and logs them with their clock time for
``joint_history_s``. A frame arrives after its exposure (its ``timestamp``, on the machine's
clock) while the arm moves on, so the joints for it are interpolated between the read-backs
around its timestamp; a timestamp outside the log (older than its oldest read-back, or not
older than its newest: no latency, or a camera on another clock) has none, and the machine
takes the newest read-back.

Units: servo angles in degrees as the arm reports them, times in seconds on the machine's
clock. Plain floats and a short list (~15 entries at 30 fps): this runs every frame.
"""

from __future__ import annotations

from collections.abc import Sequence


class JointHistory:
    """Joint read-backs ``(t, joints)`` (clock s, deg), oldest first, kept for ``keep_s``
    seconds before the newest; ``keep_s <= 0`` keeps none (then ``at`` always answers None)."""

    def __init__(self, keep_s: float) -> None:
        self.keep_s = float(keep_s)
        self.entries: list[tuple[float, tuple[float, ...]]] = []

    def add(self, t: float, joints: Sequence[float]) -> None:
        """Log the joints read back at clock time ``t`` (s), not earlier than the newest entry;
        a read-back at the same instant replaces the one before; entries older than
        ``t - keep_s`` are dropped."""
        if self.keep_s <= 0:
            return
        log = self.entries
        if log and not t > log[-1][0]:
            log.pop()  # read again at the same instant: keep the newer read-back
        log.append((t, tuple(joints)))
        horizon = t - self.keep_s
        while log[0][0] < horizon:
            log.pop(0)

    def at(self, t: float) -> tuple[float, ...] | None:
        """The joints (deg) at clock time ``t`` (s), linearly interpolated between the two
        read-backs around it; None when ``t`` is older than the oldest read-back or not older
        than the newest one."""
        log = self.entries
        if not log or not log[0][0] <= t < log[-1][0]:
            return None
        i = len(log) - 2
        while log[i][0] > t:
            i -= 1
        (t0, q0), (t1, q1) = log[i], log[i + 1]
        f = (t - t0) / (t1 - t0)
        return tuple([a + (b - a) * f for a, b in zip(q0, q1)])

    def clear(self) -> None:
        """Forget every read-back."""
        self.entries.clear()

    def __len__(self) -> int:
        return len(self.entries)
