"""The live status line of ``armsm pick`` and ``armsm track``: on a terminal, one line at the
bottom of stderr rewritten in place (at most ``rate_hz`` times a second) while the event lines
scroll above it; elsewhere (a pipe, a log file) only the event lines."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class StatusLine:
    """``show(text)`` replaces the status line; ``say(line)`` prints an event line above it;
    ``close()`` leaves the last status on its own line."""

    def __init__(self, stream: TextIO | None = None, rate_hz: float = 10.0) -> None:
        self.stream = stream or sys.stderr
        isatty = getattr(self.stream, "isatty", None)
        self.live = bool(isatty and isatty())
        self.period = 1.0 / rate_hz
        self._text = ""
        self._shown_t = -float("inf")

    def show(self, text: str, force: bool = False) -> None:
        """The new status (drawn on a terminal when ``rate_hz`` allows, or ``force``)."""
        self._text = text
        now = time.monotonic()
        if self.live and (force or now - self._shown_t >= self.period):
            self._shown_t = now
            self._draw()

    def say(self, line: str) -> None:
        """An event line, above the status line."""
        if self.live:
            self.stream.write("\r\x1b[K")
        self.stream.write(line + "\n")
        if self.live:
            self._draw()
        self.stream.flush()

    def close(self) -> None:
        if self.live and self._text:
            self._draw()
            self.stream.write("\n")
            self.stream.flush()
        self._text = ""

    def _draw(self) -> None:
        self.stream.write("\r\x1b[K" + self._text)
        self.stream.flush()


class RunReporter:
    """What ``armsm pick`` and ``armsm track`` show while a machine runs: every transition, and
    the decisions ``decisions`` accepts (default: all), as event lines on stderr; on a terminal
    the live ``status(machine, t)`` line below them (``t``: seconds on the machine's clock since
    the start); with ``frames_dir``, the frames of every step that changed the state (and of
    every step in the states ``also``) written there as PNG, drawn by ``annotate(frame,
    machine)``. ``on_step`` is the run loop's hook (``armsm.run.run``); it also calls every
    hook in ``watchers`` (and those added with ``watch``), each ``hook(machine, frame)``, in
    order: recorders, viewers."""

    def __init__(self, machine, status, *, decisions=None, frames_dir: str | None = None,
                 annotate=None, also: tuple[str, ...] = (), watchers=()) -> None:
        self.line = StatusLine()
        self.watchers = [w for w in watchers if w is not None]
        self.status, self.annotate, self.also = status, annotate, also
        self.start = machine.clock.now()
        self.before = machine.state
        self.saved = 0
        self.out = None
        if frames_dir is not None:
            from pathlib import Path

            from hal.atomic import remove_stale_temporaries

            self.out = Path(frames_dir)
            self.out.mkdir(parents=True, exist_ok=True)
            for tmp in self.out.glob(".*.png.*.tmp"):  # what a killed run left half-written
                remove_stale_temporaries(self.out / tmp.name[1:].split(".png.")[0]
                                         + ".png")
        machine.on_transition(lambda ev: self.line.say(
            f"{ev.t:8.2f} s  {ev.src} -> {ev.dst}  ({ev.trigger}"
            f"{': ' + ev.reason if ev.reason else ''})"))
        machine.on_decision(lambda ev: (decisions is None or decisions(ev)) and self.line.say(
            f"{ev.t:8.2f} s  decided {ev.trigger}: {ev.reason}"))

    def watch(self, hook) -> None:
        """Call ``hook(machine, frame)`` after every step too (None: nothing)."""
        if hook is not None:
            self.watchers.append(hook)

    def on_step(self, machine, frame) -> None:
        for hook in self.watchers:
            hook(machine, frame)
        if self.line.live:  # nothing to build for a pipe or a log file
            self.line.show(self.status(machine, machine.clock.now() - self.start))
        if self.out is not None and frame is not None and (
                machine.state != self.before or machine.state in self.also):
            import cv2

            from hal.atomic import write_bytes_atomic

            img = self.annotate(frame, machine)
            ok, png = cv2.imencode(".png", img)
            if not ok:
                raise ValueError(f"could not encode frame {self.saved} as PNG")
            # whole or not at all: a run killed mid-write leaves no truncated PNG
            write_bytes_atomic(self.out / f"{self.saved:05d}.png", png.tobytes())
            self.saved += 1
        self.before = machine.state

    def close(self, machine) -> None:
        """The final status line, on its own line."""
        if self.line.live:
            self.line.show(self.status(machine, machine.clock.now() - self.start), force=True)
        self.line.close()


def chain(*hooks):
    """One run-loop hook (``armsm.run.run``'s ``on_step``) that calls each of ``hooks`` in
    order (None ones left out); None when there is none."""
    live = [h for h in hooks if h is not None]
    if not live:
        return None
    if len(live) == 1:
        return live[0]

    def on_step(machine, frame) -> None:
        for hook in live:
            hook(machine, frame)

    return on_step
