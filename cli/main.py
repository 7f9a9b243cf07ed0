"""The ``armsm`` command: a click group whose subcommands live in sibling modules.

Errors the library raises on purpose (bad input, unreachable target, device not answering, alarm)
end the command with one line on stderr and a non-zero exit code, never a traceback:

==== =====================================================
code meaning
==== =====================================================
1    other error (bad file, bad value...)
2    usage error (click)
3    target unreachable: nothing was sent to the arm
4    device not answering / link failure
5    arm alarm active / motion failed / a run that faulted or ended stopped
6    a run that gave up: ``--max-time`` (or the end of the camera) with the work not done
130  interrupted (Ctrl-C): the arm was halted
==== =====================================================

Runs (``pick``, ``track``, ``camera``) exit through ``exit_for(result)``, which also says on
stderr, in one line, why a run that did not do its work ended.
"""

from __future__ import annotations

import sys

import click

from hal.errors import (
    AlarmError,
    HalError,
    MotionTimeout,
    NotRespondingError,
    UnreachableError,
)

EXIT_ERROR, EXIT_USAGE, EXIT_UNREACHABLE, EXIT_NO_ANSWER, EXIT_ALARM = 1, 2, 3, 4, 5
EXIT_GAVE_UP, EXIT_INTERRUPTED = 6, 130


def exit_for(result, what: str) -> int:
    """The exit code of a run (``armsm.run.RunResult``); for a run that did not do its work,
    one line on stderr saying why (``what`` names the run, e.g. ``pick``)."""
    if result.ok:
        return 0
    if result.reason == "interrupted":
        code, why = EXIT_INTERRUPTED, "interrupted: the arm was halted"
    elif result.faults or result.state == "stopped":
        code = EXIT_ALARM
        why = f"ended in {result.state}" + (f": {result.faults[-1]}" if result.faults else "")
    else:
        code = EXIT_GAVE_UP
        why = (f"gave up ({result.reason}) after {result.time_s:.1f} s on the "
               f"{result.clock} clock, in {result.state}")
    click.echo(f"armsm: {what}: {why}", err=True)
    return code


def exit_code_for(exc: BaseException) -> int:
    """The exit code for an error the library raised on purpose."""
    if isinstance(exc, UnreachableError):
        return EXIT_UNREACHABLE
    if isinstance(exc, NotRespondingError):
        return EXIT_NO_ANSWER
    if isinstance(exc, (AlarmError, MotionTimeout)):
        return EXIT_ALARM
    return EXIT_ERROR


class ArmsmGroup(click.Group):
    """A click group that turns expected errors into one line on stderr."""

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except BrokenPipeError:  # the reader went away (``armsm ... | head``): stop quietly
            import os

            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())  # so that the exit's flush cannot fail
            ctx.exit(EXIT_ERROR)
        except (HalError, OSError, ValueError) as exc:
            click.echo(f"armsm: error: {exc}", err=True)
            ctx.exit(exit_code_for(exc))


@click.group(cls=ArmsmGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="armsm")
def cli() -> None:
    """Vision-guided pick-and-place for low-cost robot arms."""


def _register() -> None:
    from cli.arm import arm
    from cli.bus import bus
    from cli.calibrate import calibrate
    from cli.camera import camera
    from cli.carrier import carrier
    from cli.detect import detect
    from cli.graph import graph
    from cli.locate import locate
    from cli.pick import pick
    from cli.record import record
    from cli.sim import sim
    from cli.table import table
    from cli.track import track

    calibrate.add_command(table)
    for command in (arm, bus, calibrate, camera, carrier, detect, graph, locate, pick, record,
                    sim, track):
        cli.add_command(command)


_register()


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point."""
    cli.main(args=argv, prog_name="armsm")


if __name__ == "__main__":  # pragma: no cover
    main(sys.argv[1:])
