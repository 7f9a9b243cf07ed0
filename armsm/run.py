"""The run loop: one place that drives a machine frame by frame, for the CLI, the tests, the
benchmarks and any application that embeds a machine::

    import hal
    from armsm.pick import PickAndPlace
    from armsm.run import run

    machine = PickAndPlace(arm, table)
    machine.semaphore("green")
    result = run(machine, camera, until="cycle")      # one pick cycle, then homed
    print(result.placed, result.reason, result.ok)

Each iteration: pump the bus link (the semaphore, commands and presence go to the machine
before it steps), take the next item from the source (a camera frame, or the observations a
bus feed received), ``machine.step(item)`` (every observation, oldest first; ``None`` when
there is nothing), flush what the machine reported (after its arm commands), call
``on_step``, check the end condition, and pace the clock.

Time. ``time_s`` is measured on the machine's clock. A virtual clock (``ManualClock``: the
simulators, ``fake://``) that nothing else moved during an iteration (the simulators' cameras
advance it by one frame period per read) is advanced by one frame period, ``1 / fps``; with
``speed`` the virtual clock is paced against the wall, ``speed`` simulated seconds per wall
second (the bus is pumped while waiting), else it runs as fast as it can. On a real clock the
loop waits where there is something to wait for: the camera's ``read()`` (one frame period),
the bus feed (up to ``1 / fps`` for an observation), or ``1 / fps`` when the source had
nothing; ``rate`` caps the iterations per wall second.

The end. ``until="cycle"``: the machine completed one work cycle (``machine.cycles`` grew:
pick — the plan carried out, or nothing to do, and the arm homed; track — a grasped tag placed
and the arm back at its recognition posture); ``"stopped"``: the machine reached ``stopped``
(a service that runs until told to stop); a callable ``until(machine) -> bool``; ``None``:
only ``max_time`` (machine-clock seconds) or the end of the camera's stream
(``stop_when_no_frame``) ends it. Every run also ends when the machine stops, at ``max_time``,
and on Ctrl-C (``KeyboardInterrupt``), which halts the arm (``machine.stop``) before returning.

The result says why the run ended (``reason``) and whether the work asked for was done
(``ok``): the condition was met, with no fault on the way, and the machine was not stopped by
an error.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

#: why a run ended (``RunResult.reason``)
REASONS = ("cycle", "stopped", "until", "max-time", "no-frame", "interrupted")


@dataclass(frozen=True)
class RunResult:
    """What a run did. ``reason``: one of ``REASONS``; ``ok``: the work asked for was done;
    ``state``: the machine's state at the end; ``cycles``: work cycles completed during the run;
    ``placed``: bricks (pick) or tags (track) placed during the run; ``skipped``: the bricks the
    run's plans skipped, with their reasons (pick); ``nothing_to_do``: a plan found nothing to
    move; ``faults``: the reasons of every fault (and of a stop caused by an error) during the
    run, oldest first; ``time_s``: seconds on the machine's clock, which is ``clock``
    (``"virtual"`` or ``"wall"``); ``wall_s``: wall-clock seconds; ``steps``: machine steps in
    the run; ``summary``: the machine's own ``summary()`` at the end."""

    reason: str
    ok: bool
    state: str
    cycles: int = 0
    placed: int = 0
    skipped: list = field(default_factory=list)
    nothing_to_do: bool = False
    faults: list = field(default_factory=list)
    time_s: float = 0.0
    clock: str = "wall"
    wall_s: float = 0.0
    steps: int = 0
    summary: dict = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """The JSON form: the machine's summary, then the run's own fields (``time_s`` on
        ``clock``; ``ended``: the reason)."""
        out = dict(self.summary)
        out.update({"ended": self.reason, "ok": self.ok, "state": self.state,
                    "cycles": self.cycles, "placed": self.placed, "skipped": self.skipped,
                    "nothing_to_do": self.nothing_to_do, "faults": list(self.faults),
                    "time_s": round(self.time_s, 3), "clock": self.clock,
                    "wall_s": round(self.wall_s, 3), "steps": self.steps})
        return out


def is_virtual(clock: Any) -> bool:
    """True for a clock that moves only when advanced (``hal.clock.ManualClock``)."""
    from hal.clock import ManualClock

    return isinstance(clock, ManualClock)


def run(machine: Any, camera: Any = None, *, feed: Any = None, link: Any = None,
        until: Any = "cycle", max_time: float | None = None, fps: float = 30.0,
        speed: float | None = None, rate: float | None = None,
        stop_when_no_frame: bool = False,
        on_step: Callable[[Any, Any], None] | None = None) -> RunResult:
    """Drive ``machine`` until ``until`` (see the module docstring) and return a ``RunResult``.

    ``machine``: an ``armsm.core.MachineBase`` (its ``clock``, ``step``, ``state``, ``cycles``,
    ``log``, ``stop``). ``camera``: a ``hal.camera.Camera`` (``read()``), or ``feed``: a bus
    observation feed (``armsm.bus.link.DetectionFeed``: ``take()``), or neither (the machine
    steps with ``None``). ``link``: an ``armsm.bus.link.MachineLink`` to pump. ``max_time``:
    seconds on the machine's clock. ``fps``: frame period of a virtual clock and the wait for a
    feed (frames per second, > 0). ``speed``: virtual seconds per wall second (None: as fast as
    possible). ``rate``: at most this many iterations per wall second (None: no cap).
    ``stop_when_no_frame``: end (reason ``no-frame``) when the camera returns no frame (the end
    of a recording). ``on_step(machine, item)``: called after every iteration with the last
    item stepped (status lines, saving frames, other agents' steps in a test)."""
    if until not in ("cycle", "stopped", None) and not callable(until):
        raise ValueError(f"until must be 'cycle', 'stopped', None or a callable, not {until!r}")
    if camera is not None and feed is not None:
        raise ValueError("give a camera or a feed, not both")
    for name, v in (("fps", fps), ("speed", speed), ("rate", rate), ("max_time", max_time)):
        if v is not None and not (v > 0 and v < float("inf")):
            raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
    clock = machine.clock
    virtual = is_virtual(clock)
    period = 1.0 / fps
    start, wall0 = clock.now(), time.monotonic()
    first_event, cycles0, steps0 = len(machine.log.events), machine.cycles, machine.steps
    iterations, reason = 0, "max-time"
    try:
        while True:
            t0 = clock.now()
            items = _take(camera, feed, link, 0.0 if virtual else period)
            if camera is not None and items[0] is None and stop_when_no_frame:
                reason = "no-frame"
                break
            for item in items:
                machine.step(item)
            if link is not None:
                link.flush()  # what the step reported, after its arm commands
            if on_step is not None:
                on_step(machine, items[-1])
            iterations += 1
            ended = _ended(machine, until, cycles0)
            if ended is not None:
                reason = ended
                break
            if max_time is not None and clock.now() - start >= max_time:
                break
            _pace(clock, virtual, t0, period, speed, rate, start, wall0, iterations, link,
                  waited=camera is not None or (feed is not None and items[0] is not None))
    except KeyboardInterrupt:
        machine.stop("interrupted (Ctrl-C)")
        if link is not None:
            link.flush()
        reason = "interrupted"
    return _result(machine, reason, until, virtual, start, wall0, first_event, cycles0,
                   steps0)


def _take(camera: Any, feed: Any, link: Any, wait_s: float) -> list:
    """Pump the link, then the items to step with: the camera's next frame, or every
    observation the feed received (oldest first; ``wait_s``: how long the bus may wait for
    one on a real clock), or ``[None]``."""
    if link is not None:  # wait for the bus only when the feed holds nothing yet
        link.pump(wait_s if feed is not None and not feed.pending else 0.0)
    if feed is None:
        return [camera.read() if camera is not None else None]
    if link is None:  # a feed of its own drains the bus itself
        feed.update(0.0 if feed.pending else wait_s)
    return feed.take() or [None]


def _ended(machine: Any, until: Any, cycles0: int) -> str | None:
    if until == "cycle" and machine.cycles > cycles0:
        return "cycle"
    if callable(until) and until(machine):
        return "until"
    if machine.state == "stopped":
        return "stopped"
    return None


def _pace(clock: Any, virtual: bool, t0: float, period: float, speed: float | None,
          rate: float | None, start: float, wall0: float, n: int, link: Any,
          waited: bool) -> None:
    """Wait as the module docstring says, between two iterations."""
    if virtual:
        if clock.now() == t0:  # nothing moved the virtual clock: one frame period
            clock.advance(period)
        if speed is not None:
            _wait_until(wall0 + (clock.now() - start) / speed, link)
    elif not waited and rate is None:
        if link is not None:
            link.pump(period)
        else:
            clock.sleep(period)
    if rate is not None:
        _wait_until(wall0 + n / rate, link)


def _wait_until(due: float, link: Any) -> None:
    """Wait (wall clock) until ``due``, pumping the bus link meanwhile."""
    while (left := due - time.monotonic()) > 0:
        if link is not None:
            link.pump(left)
        else:
            time.sleep(left)


def _result(machine: Any, reason: str, until: Any, virtual: bool, start: float, wall0: float,
            first_event: int, cycles0: int, steps0: int) -> RunResult:
    events = machine.log.events[first_event:]
    faults = [e.reason for e in events if e.kind == "transition" and e.dst == "fault"]
    faults += [e.reason for e in events if e.kind == "transition" and e.dst == "stopped"
               and not machine.stop_requested]
    decisions = [e for e in events if e.kind == "decision"]
    skipped = [e.data["skip"] for e in decisions if e.trigger == "skip" and "skip" in e.data]
    reached = reason in ("cycle", "until") or (reason == "stopped" and until == "stopped") \
        or (reason in ("no-frame", "max-time") and until is None)
    ok = reached and not faults and (machine.state != "stopped" or until == "stopped")
    return RunResult(
        reason=reason, ok=ok, state=machine.state, cycles=machine.cycles - cycles0,
        placed=sum(1 for e in decisions if e.trigger == "placed"), skipped=skipped,
        nothing_to_do=any(e.trigger == "nothing" for e in events), faults=faults,
        time_s=machine.clock.now() - start, clock="virtual" if virtual else "wall",
        wall_s=time.monotonic() - wall0, steps=machine.steps - steps0,
        summary=machine.summary())
