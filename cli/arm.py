"""``armsm arm --hal URI ...``: drive an arm directly (info, pose, home, move, joints, grip,
suction, buzzer, torque, alarms, stop). Every motion waits for completion unless ``--no-wait``.
Commands for a capability an arm lacks (a DOFBOT's suction cup, a Magician's buzzer) end with one
error line. A motion that did not run says how far it got, in its error line (``[not sent]``,
``[sent, not executed]``, ``[uncertain]``) and its exit code (4, 7, 8: ``cli/main.py``): "done"
is printed only for a motion the arm ran."""

from __future__ import annotations

import click

import hal
from cli.options import POSITIVE, Finite, to_json
from hal.arm import GRIP_ACTIONS, MOVE_MODES, Arm, Motion
from hal.errors import NotSupportedError


class _ArmContext:
    def __init__(self, uri: str, as_json: bool, timeout: float | None) -> None:
        self.uri, self.as_json, self.timeout = uri, as_json, timeout
        self._arm: Arm | None = None

    @property
    def arm(self) -> Arm:
        if self._arm is None:
            self._arm = hal.open_arm(self.uri)
        return self._arm

    def close(self) -> None:
        if self._arm is not None:
            self._arm.close()

    def emit(self, data: dict, text: str) -> None:
        click.echo(to_json(data) if self.as_json else text)

    def finish(self, motion: Motion, wait: bool) -> None:
        if wait:
            self.arm.wait(motion, timeout=self.timeout)
        data = {"motion": motion.as_dict(), "done": wait}
        if wait and motion.kind in ("move", "joints", "home"):
            data["pose"] = self.arm.pose().as_dict()
        text = f"{motion.kind}: {'done' if wait else 'queued'} (index {motion.index})"
        if "pose" in data:
            p = data["pose"]
            text += f"; pose x={p['x']:.2f} y={p['y']:.2f} z={p['z']:.2f} r={p['r']:.2f}"
        self.emit(data, text)


pass_ctx = click.make_pass_decorator(_ArmContext)
wait_option = click.option("--wait/--no-wait", default=True, show_default=True,
                           help="Wait until the motion has finished.")


@click.group()
@click.option("--hal", "uri", default=None, metavar="URI",
              help="Arm URI: dobot+serial:///dev/ttyUSB0, dobot+udp://192.168.4.1:8899, "
                   "dofbot+i2c:///dev/i2c-7, dofbot+serial:///dev/ttyUSB0, fake:// "
                   "(default, said on stderr: the fake arm).")
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output (one JSON object).")
@click.option("--timeout", type=POSITIVE, default=None, metavar="S",
              help="Motion timeout in seconds (default: twice the expected time + 5 s).")
@click.pass_context
def arm(ctx: click.Context, uri: str | None, as_json: bool, timeout: float | None
        ) -> None:
    """Drive an arm directly."""
    if uri is None:
        click.echo("armsm: no --hal: using the fake arm (fake://)", err=True)
        uri = "fake://"
    state = _ArmContext(uri, as_json, timeout)
    ctx.obj = state
    ctx.call_on_close(state.close)


@arm.command()
@pass_ctx
def info(c: _ArmContext) -> None:
    """Model, name, serial number, firmware and capabilities."""
    i = c.arm.info()
    c.emit(i.as_dict(), f"{i.model} name={i.name!r} serial={i.serial} firmware={i.firmware} "
                        f"capabilities={','.join(sorted(i.capabilities)) or '-'}")


@arm.command()
@pass_ctx
def pose(c: _ArmContext) -> None:
    """Tool position (mm), rotation (deg) and joint angles (deg)."""
    p = c.arm.pose()
    joints = " ".join(f"{j:.2f}" for j in p.joints)
    c.emit(p.as_dict(), f"x={p.x:.2f} y={p.y:.2f} z={p.z:.2f} r={p.r:.2f} joints={joints}")


@arm.command()
@wait_option
@pass_ctx
def home(c: _ArmContext, wait: bool) -> None:
    """Run the homing procedure."""
    c.finish(c.arm.home(), wait)


@arm.command(context_settings={"ignore_unknown_options": True})
@click.argument("x", type=Finite())
@click.argument("y", type=Finite())
@click.argument("z", type=Finite())
@click.argument("r", type=Finite(), default=0.0, required=False)
@click.option("--mode", type=click.Choice(MOVE_MODES), default="movj", show_default=True)
@wait_option
@pass_ctx
def move(c: _ArmContext, x: float, y: float, z: float, r: float, mode: str, wait: bool) -> None:
    """Move the tool to X Y Z (mm) with rotation R (deg, default 0; DOFBOT: wrist roll)."""
    c.finish(c.arm.move_to(x, y, z, r, mode=mode), wait)


@arm.command(context_settings={"ignore_unknown_options": True})
@click.argument("angles", type=Finite(), nargs=-1, required=True)
@wait_option
@pass_ctx
def joints(c: _ArmContext, angles: tuple[float, ...], wait: bool) -> None:
    """Move to joint ANGLES (deg): J1 J2 J3 J4 (Magician), S1..S5 [S6] servo angles (DOFBOT)."""
    c.finish(c.arm.move_joints(angles), wait)


@arm.command()
@click.argument("action", type=click.Choice(GRIP_ACTIONS))
@wait_option
@pass_ctx
def grip(c: _ArmContext, action: str, wait: bool) -> None:
    """Open or close the gripper, or switch its actuator off."""
    c.finish(c.arm.gripper(action), wait)


@arm.command()
@click.argument("state", type=click.Choice(["on", "off"]))
@wait_option
@pass_ctx
def suction(c: _ArmContext, state: str, wait: bool) -> None:
    """Switch the suction cup on or off."""
    c.finish(c.arm.suction(state == "on"), wait)


@arm.command(context_settings={"ignore_unknown_options": True})
@click.argument("seconds", type=Finite(min=0))
@pass_ctx
def buzzer(c: _ArmContext, seconds: float) -> None:
    """Sound the buzzer for SECONDS (0 switches it off); arms with a buzzer only."""
    c.arm.buzzer(seconds)
    c.emit({"buzzer_s": seconds}, f"buzzer: {seconds:g} s" if seconds > 0 else "buzzer: off")


@arm.command()
@click.argument("state", type=click.Choice(["on", "off"]))
@pass_ctx
def torque(c: _ArmContext, state: str) -> None:
    """Switch the servos' holding torque on or off (off: move the arm by hand)."""
    a = c.arm
    if "torque" not in a.capabilities:
        raise NotSupportedError(f"{a.model} has no torque switch")
    a.torque(state == "on")
    c.emit({"torque": state == "on"}, f"torque: {state}")


@arm.command()
@click.option("--clear", is_flag=True, help="Clear the alarms (and drop queued commands).")
@pass_ctx
def alarms(c: _ArmContext, clear: bool) -> None:
    """List active alarms; exit 5 if any is active (unless --clear cleared them)."""
    active = c.arm.alarms()
    if clear and active:
        c.arm.clear_alarms()
    data = {"alarms": [{"code": a.code, "name": a.name} for a in active], "cleared": clear}
    text = "\n".join(str(a) for a in active) if active else "no alarms"
    if clear and active:
        text += "\ncleared"
    c.emit(data, text)
    if active and not clear:
        raise click.exceptions.Exit(5)


@arm.command()
@pass_ctx
def stop(c: _ArmContext) -> None:
    """Stop now and drop every queued command."""
    c.arm.stop()
    c.emit({"stopped": True}, "stopped")
