"""The ``armsm`` command: a click group whose subcommands live in sibling modules.

Errors the library raises on purpose (bad input, unreachable target, device not answering, alarm)
end the command with one line on stderr and a non-zero exit code, never a traceback:

==== =====================================================
code meaning
==== =====================================================
1    other error (bad file, bad value...)
2    usage error: a bad option or argument (NaN, inf, out of range), an output that is an input
3    target unreachable: nothing was sent to the arm
4    device not answering / link failure: a motion, if any, was not sent
5    arm alarm active / motion failed / a run that faulted or ended stopped
6    a run that gave up: ``--max-time`` (or the end of the camera) with the work not done
7    motion sent, not executed: the arm had it but did not run it to its end (another client
     cleared the queue or stopped the arm, a restart); it will not run later
8    motion uncertain: sent, and whether it ran cannot be told (another client's commands ran,
     the link died after sending, the arm ended away from the target): look at the arm
70   internal error: a bug, please report it (``ARMSM_DEBUG=1`` shows the traceback)
130  interrupted (Ctrl-C): the arm was halted
==== =====================================================

Every failure is one line on stderr (``armsm: error: ...``, ``armsm: usage error: ...``) and
one of these codes; never a traceback (unless ``ARMSM_DEBUG=1``). Library errors map to codes
through ``EXIT_CODES`` (the first matching class wins: add new ones there).

Runs (``pick``, ``track``, ``camera``) exit through ``exit_for(result)``, which also says on
stderr, in one line, why a run that did not do its work ended.
"""

from __future__ import annotations

import os
import sys

import click

from hal.errors import (
    NOT_EXECUTED,
    NOT_SENT,
    AlarmError,
    HalError,
    MotionError,
    MotionTimeout,
    NotRespondingError,
    UnreachableError,
)

EXIT_ERROR, EXIT_USAGE, EXIT_UNREACHABLE, EXIT_NO_ANSWER, EXIT_ALARM = 1, 2, 3, 4, 5
EXIT_GAVE_UP, EXIT_INTERNAL, EXIT_INTERRUPTED = 6, 70, 130
EXIT_NOT_EXECUTED, EXIT_UNCERTAIN = 7, 8  # a motion sent but not run / perhaps run
#: every exit code a command can end with (``EXIT_CODES`` maps the library's errors to them)
DOCUMENTED_EXIT_CODES = frozenset({0, EXIT_ERROR, EXIT_USAGE, EXIT_UNREACHABLE, EXIT_NO_ANSWER,
                                   EXIT_ALARM, EXIT_GAVE_UP, EXIT_NOT_EXECUTED, EXIT_UNCERTAIN,
                                   EXIT_INTERNAL, EXIT_INTERRUPTED})
#: the environment variable that lets an internal error show its traceback
DEBUG_ENV = "ARMSM_DEBUG"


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


#: (error class, exit code) in order, the first match wins; other expected errors (``HalError``,
#: ``OSError``, ``ValueError`` and its file/config/calibration errors) exit ``EXIT_ERROR``
EXIT_CODES: list[tuple[type[BaseException], int]] = [
    (UnreachableError, EXIT_UNREACHABLE),
    (NotRespondingError, EXIT_NO_ANSWER),
    (AlarmError, EXIT_ALARM),
    (MotionTimeout, EXIT_ALARM),
]
#: errors the library raises on purpose: one line and ``exit_code_for``'s code
EXPECTED_ERRORS: tuple[type[BaseException], ...] = (HalError, OSError, ValueError)


def exit_code_for(exc: BaseException) -> int:
    """The exit code for an error the library raised on purpose."""
    if isinstance(exc, MotionError):  # by how far the motion got (``MotionError.sent``)
        return {NOT_SENT: EXIT_NO_ANSWER, NOT_EXECUTED: EXIT_NOT_EXECUTED}.get(exc.sent,
                                                                           EXIT_UNCERTAIN)
    for cls, code in EXIT_CODES:
        if isinstance(exc, cls):
            return code
    return EXIT_ERROR


def one_line(text: object) -> str:
    """``text`` with every run of whitespace (newlines included) made one space."""
    return " ".join(str(text).split())


class ArmsmGroup(click.Group):
    """A click group that is the one error boundary: expected errors, usage errors and, as a
    last resort, unexpected exceptions all end as one line on stderr and a documented code."""

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except (click.exceptions.Exit, click.exceptions.Abort, click.ClickException):
            raise
        except BrokenPipeError:  # the reader went away (``armsm ... | head``): stop quietly
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())  # so that the exit's flush cannot fail
            ctx.exit(EXIT_ERROR)
        except EXPECTED_ERRORS as exc:
            click.echo(one_line(f"armsm: error: {exc}"), err=True)
            ctx.exit(exit_code_for(exc))
        except KeyboardInterrupt:
            click.echo("armsm: interrupted", err=True)
            ctx.exit(EXIT_INTERRUPTED)
        except Exception as exc:  # the last resort: a bug, not a traceback for the user
            if os.environ.get(DEBUG_ENV, "") not in ("", "0"):
                raise
            click.echo(one_line(f"armsm: internal error: {type(exc).__name__}: {exc}; please "
                                f"report it ({DEBUG_ENV}=1 shows the traceback)"), err=True)
            ctx.exit(EXIT_INTERNAL)

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True,
             **extra):
        """click's ``main``, with usage errors as one line (``armsm: usage error: ...``)."""
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode, **extra)
        try:
            rv = super().main(args, prog_name, complete_var, False, **extra)
            code = rv if isinstance(rv, int) and not isinstance(rv, bool) else 0
        except click.exceptions.NoArgsIsHelpError as exc:
            exc.show()
            code = exc.exit_code
        except click.ClickException as exc:
            hint = ""
            if isinstance(exc, click.UsageError) and exc.ctx is not None:
                hint = f" (see '{exc.ctx.command_path} --help')"
            kind = "usage error" if isinstance(exc, click.UsageError) else "error"
            click.echo(one_line(f"armsm: {kind}: {exc.format_message()}") + hint, err=True)
            code = exc.exit_code
        except click.exceptions.Abort:
            click.echo("armsm: interrupted", err=True)
            code = EXIT_INTERRUPTED
        sys.exit(code)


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
    from cli.printcmd import print_group
    from cli.record import record
    from cli.replay import replay
    from cli.sim import sim
    from cli.table import table
    from cli.track import track
    from cli.view import view

    calibrate.add_command(table)
    for command in (arm, bus, calibrate, camera, carrier, detect, graph, locate, pick,
                    print_group, record, replay, sim, track, view):
        cli.add_command(command)


_register()


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point."""
    cli.main(args=argv, prog_name="armsm")


if __name__ == "__main__":  # pragma: no cover
    main(sys.argv[1:])
