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

import importlib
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


#: the subcommands: name -> ("module:attribute", the one-line summary ``armsm --help`` shows).
#: A command's module is imported only when the command is run or its own help is asked for,
#: so ``armsm --help`` and ``armsm arm ...`` load no other command's module (issue 15); the
#: summaries are the commands' own (``tests/test_cli_lazy.py`` checks that they agree).
COMMANDS: dict[str, tuple[str, str]] = {
    "arm": ("cli.arm:arm", "Drive an arm directly."),
    "bus": ("cli.bus:bus",
            "Watch and poke the bus between arms, cameras, the carrier and the operator."),
    "calibrate": ("cli.calibrate:calibrate",
                  "Calibrate the camera (intrinsics) and, later, its placement."),
    "camera": ("cli.camera:camera",
               'Publish what the camera sees on the bus, announced as role "camera".'),
    "carrier": ("cli.carrier:carrier", "Deliver bricks, turn the semaphore green, wait for the "
                "arm, turn it red and leave."),
    "detect": ("cli.detect:detect", "Detect AprilTags in IMAGE files (pixels: OpenCV "
               "pixel-centre convention; pose: mm)."),
    "graph": ("cli.graph:graph",
              "Print the diagram of MACHINE, drawn from its state and transition tables."),
    "locate": ("cli.locate:locate", "Locate tags and bricks in SOURCE: an image file, or a "
               "camera URI (recorded://DIR, sim://scene.yaml, opencv://0) whose frames are "
               "tracked and smoothed."),
    "pick": ("cli.pick:pick",
             "Carry each brick to the drop-off tag of its colour once the semaphore is green."),
    "print": ("cli.printcmd:print_group",
              "Printable targets: tag sheets and chessboards, at exact scale (mm)."),
    "record": ("cli.record:record",
               "Record frames (colour, depth, ground truth, timestamps) from a camera."),
    "replay": ("cli.replay:replay",
               "Replay a recorded run's camera through the machine that recorded it."),
    "sim": ("cli.sim:sim", "Device simulators."),
    "track": ("cli.track:track", "Follow a tag until centred and still, grasp it, place it and "
              "return (one cycle)."),
    "view": ("cli.view:view",
             "Serve a live page of a bus cell (--bus) or a camera preview (--camera)."),
}


class LazyGroup(ArmsmGroup):
    """The top-level group: subcommands from ``COMMANDS``, each imported on first use (the
    pattern of click's documentation, "Lazily Loading Subcommands"), and a command list drawn
    from the table's summaries without importing anything."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted({*COMMANDS, *self.commands})

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name not in self.commands and cmd_name in COMMANDS:
            module_name, attr = COMMANDS[cmd_name][0].split(":")
            command = getattr(importlib.import_module(module_name), attr)
            self.add_command(command, cmd_name)
        return self.commands.get(cmd_name)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        names = self.list_commands(ctx)
        limit = formatter.width - 6 - max(map(len, names))
        rows = []
        for name in names:
            if name in self.commands:
                if self.commands[name].hidden:  # as click's own listing does
                    continue
                summary = self.commands[name].get_short_help_str(limit)
            else:
                summary = click.Command(name, help=COMMANDS[name][1]).get_short_help_str(limit)
            rows.append((name, summary))
        with formatter.section("Commands"):
            formatter.write_dl(rows)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="armsm")
def cli() -> None:
    """Vision-guided pick-and-place for low-cost robot arms."""


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point."""
    cli.main(args=argv, prog_name="armsm")


if __name__ == "__main__":  # pragma: no cover
    main(sys.argv[1:])
