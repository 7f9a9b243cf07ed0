"""The carrier (seed 001's robotic car, played there by a person): a bus agent that brings
bricks to the arm, turns the semaphore green, waits for the arm to finish and leaves.

    arriving ──arm present, state known──▶ delivering ──delivery acknowledged──▶ green
       │ arm already busy (paused/executing: we are back after a restart) ──────────▲
    green ──arm back in waiting──▶ leaving (red) ──▶ gone       arm stopped / timeouts ─▶ failed
    green ──every arm gone (liveliness)──▶ arm-lost (red) ──an arm back──▶ arriving
                                              └── none back in ``wait_arm_s`` ──▶ failed

Delivery is a ``deliver`` command (the simulator's ``SimDock`` adds the bricks to its scene and
acknowledges); a carrier without cargo to send (``cargo=None``: a real car, whose bricks are
physically there when it arrives) skips it and turns green on arrival. The semaphore colour is
re-published every ``repeat_s`` seconds for late joiners (the arm acts on changes only). The
carrier announces itself as role ``carrier``: when it dies, the arm pauses after its current
motion. When the arm dies while the carrier waits for it, the carrier turns the semaphore red (a
restarted arm must not start on a stale green) and waits up to ``wait_arm_s`` for an arm to come
back; then it starts over as on arrival: resumes an arm that is busy with the bricks, delivers to
one that is not. The arm is done when it reports ``waiting`` again (a transition event or its
state, after having been seen busy) — also when that report arrives after its liveliness is
gone, as it may when an arm process ends its cycle and exits. All times are wall-clock seconds.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from armsm.bus import Bus, Message, Presence

log = logging.getLogger("armsm.carrier")

BUSY = ("perceiving", "planning", "paused", "executing", "done", "homing")


def cargo_from_scene(path: str | Path) -> list[dict]:
    """The bricks of a scene file as ``deliver`` command entries (mm, deg)."""
    from hal.simcam import load_scene_file

    doc = load_scene_file(path)
    return [{"color": b["color"], "x_mm": float(b["x_mm"]), "y_mm": float(b["y_mm"]),
             "yaw_deg": float(b.get("yaw_deg", 0.0))} for b in doc.get("bricks", [])]


class Carrier:
    """The agent; drive it with ``run()`` or ``step()`` in a loop (see the module docstring)."""

    def __init__(self, bus: Bus, cargo: list[dict] | None, *, wait_arm_s: float = 30.0,
                 ack_s: float = 10.0, job_s: float = 600.0, repeat_s: float = 1.0,
                 on_phase: Callable[[str, str], None] | None = None) -> None:
        self.bus, self.cargo = bus, cargo
        self.wait_arm_s, self.ack_s, self.job_s, self.repeat_s = wait_arm_s, ack_s, job_s, repeat_s
        self.on_phase = on_phase
        self.phase, self.reason = "arriving", ""
        self.arms: set[str] = set()
        self.arm_state: str | None = None
        self.color = "red"
        self._deliver_seq = 0
        self._busy: str | None = None  #: the arm seen busy since green
        self._since = time.monotonic()
        self._sent_color_t = 0.0
        bus.subscribe("state", "events")
        bus.watch_presence()
        bus.announce("carrier")

    def _go(self, phase: str, reason: str) -> None:
        if phase == "green":  # the arm must be seen busy before "waiting" means done
            self._busy = None
        self.phase, self.reason, self._since = phase, reason, time.monotonic()
        log.info("carrier: %s (%s)", phase, reason)
        if self.on_phase is not None:
            self.on_phase(phase, reason)

    def _semaphore(self, color: str, reason: str) -> None:
        self.color = color
        self._sent_color_t = time.monotonic()
        self.bus.publish("semaphore", {"color": color, "reason": reason})

    def step(self, timeout: float = 0.05) -> str:
        """Handle what arrived (waiting up to ``timeout`` s) and move on; returns the phase."""
        for item in self.bus.poll(timeout):
            if isinstance(item, Presence):
                if item.role == "arm":
                    self._arm_presence(item)
            else:
                self._message(item)
        waited = time.monotonic() - self._since
        if self.phase == "arm-lost":
            if self.arms:  # its state: what it said since it appeared (``_arm_presence``)
                self._go("arriving", "an arm is back")
            elif waited > self.wait_arm_s:
                self._go("failed", f"{self.reason}; no arm back in {self.wait_arm_s:g} s")
        if self.phase == "arriving":
            if self.arms and self.arm_state is not None:
                if self.arm_state.split("_")[0] in BUSY:
                    self._semaphore("green", "carrier back: bricks already in place")
                    self._go("green", f"arm is {self.arm_state}: resuming")
                elif self.cargo is None:
                    self._semaphore("green", "carrier arrived")
                    self._go("green", "arrived with the bricks")
                else:
                    self._deliver_seq = self.bus.publish("commands", {"cmd": "deliver",
                                                                      "bricks": self.cargo})
                    self._go("delivering", f"{len(self.cargo)} bricks")
            elif waited > self.wait_arm_s:
                self._go("failed", f"no arm in {self.wait_arm_s:g} s")
        elif self.phase == "delivering" and waited > self.ack_s:
            self._go("failed", f"delivery not acknowledged in {self.ack_s:g} s")
        elif self.phase == "green" and waited > self.job_s:
            self._go("failed", f"arm not done in {self.job_s:g} s")
        if self.phase in ("green", "leaving", "arm-lost") and (
                time.monotonic() - self._sent_color_t >= self.repeat_s):
            self._semaphore(self.color, "repeat")
        return self.phase

    def _arm_presence(self, p: Presence) -> None:
        if p.alive:
            if self.phase == "arm-lost" and not self.arms:
                self.arm_state = None  # the state of the arm that is back, when it says it
            self.arms.add(p.sender)
            return
        self.arms.discard(p.sender)
        if not self.arms and self.phase in ("delivering", "green"):
            self._semaphore("red", "arm gone")
            self._go("arm-lost", f"arm {p.sender} gone while {self.phase}")

    def _message(self, msg: Message) -> None:
        b = msg.body
        working = self.phase in ("green", "arm-lost")  # the arm's last word still counts
        if msg.topic == "state" and isinstance(b.get("state"), str):
            self.arm_state = b["state"]
            if working and self.arm_state.split("_")[0] in BUSY:
                self._busy = msg.sender
            elif working and self.arm_state == "waiting" and self._busy == msg.sender:
                self._done("arm back in waiting")
        elif msg.topic != "events":
            return
        elif (b.get("kind") == "delivery" and self.phase == "delivering"
              and isinstance(b.get("data"), dict) and b["data"].get("to") == self.bus.sender
              and b["data"].get("ref") == self._deliver_seq):
            self._semaphore("green", "bricks delivered")
            self._go("green", "delivery acknowledged")
        elif b.get("kind") == "transition" and (
                self.phase == "green" or self.phase == "arm-lost" and self._busy == msg.sender):
            if b.get("to") == "stopped":
                self._go("failed", f"arm stopped: {b.get('reason', '')}")
            elif b.get("to") == "waiting" and b.get("from") != "waiting":
                self._done(f"arm done ({b.get('reason', '')})")

    def _done(self, reason: str) -> None:
        self._semaphore("red", "carrier leaving")
        self._go("leaving", reason)

    def run(self, timeout_s: float = 900.0) -> str:
        """Step until ``gone`` or ``failed`` (or ``timeout_s`` wall seconds); returns the
        phase."""
        end = time.monotonic() + timeout_s
        while self.phase not in ("gone", "failed"):
            if time.monotonic() > end:
                self._go("failed", f"gave up after {timeout_s:g} s")
                break
            self.step()
            if self.phase == "leaving" and time.monotonic() - self._since > 0.2:
                self.bus.withdraw("carrier")  # after the red has had time to arrive
                self._go("gone", "left the cell")
        return self.phase


def describe(carrier: Carrier) -> dict[str, Any]:
    """A JSON-able summary of the carrier's run."""
    return {"phase": carrier.phase, "reason": carrier.reason,
            "bricks": None if carrier.cargo is None else len(carrier.cargo),
            "arm_state": carrier.arm_state}
