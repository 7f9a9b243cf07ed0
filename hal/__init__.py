"""Hardware abstraction layer: the only package that knows wire formats and devices.

``open_arm(uri)`` and ``open_camera(uri)`` choose a backend from a URI, as pyserial's
``serial_for_url`` does::

    dobot+serial:///dev/ttyUSB0?baud=115200     Dobot Magician over USB serial (any pyserial URL
    dobot+serial://socket://127.0.0.1:7777      works after ``dobot+serial://``: socket://, spy://)
    dobot+udp://192.168.4.1:8899                Dobot Magician WiFi module (UDP)
    fake://?model=magician                      in-memory arm that records every command
    dofbot+i2c:///dev/i2c-7?addr=0x15           Yahboom DOFBOT Pro on I2C (needs smbus2: [i2c])
    dofbot+serial:///dev/ttyUSB0                Yahboom DOFBOT SE over serial (any pyserial URL)

    recorded://DIR?speed=max|recorded           replays a recording (colour, depth, truth)
    opencv://0?width=640&height=480             a camera through OpenCV's VideoCapture
    sim://SCENE.yaml?frames=N                   renders a scene (tags, bricks) with ground truth;
                                                as an arm URI: the closed-loop simulator's arm,
                                                and the camera URI then gives its world's camera
"""

from __future__ import annotations

from hal.arm import Alarm, Arm, ArmInfo, Motion, Pose
from hal.clock import Clock, ManualClock, SystemClock
from hal.errors import (
    AlarmError,
    ArmError,
    CommandUncertainError,
    HalError,
    MotionTimeout,
    NotRespondingError,
    NotSupportedError,
    ProtocolError,
    UnreachableError,
    UriError,
)
from hal.uri import DeviceUri, arm_factory, camera_factory, parse_uri, register_arm, register_camera

__all__ = [
    "Alarm", "Arm", "ArmInfo", "Motion", "Pose", "Clock", "ManualClock", "SystemClock",
    "AlarmError", "ArmError", "CommandUncertainError", "HalError", "MotionTimeout",
    "NotRespondingError", "NotSupportedError", "ProtocolError", "UnreachableError", "UriError",
    "DeviceUri", "parse_uri", "register_arm", "register_camera", "open_arm", "open_camera",
]


def _builtin_backends() -> None:
    # Factories import their backend lazily so that ``import hal`` stays cheap.
    def dobot_serial(uri: DeviceUri) -> Arm:
        from hal.dobot.driver import open_serial

        return open_serial(uri)

    def dobot_udp(uri: DeviceUri) -> Arm:
        from hal.dobot.driver import open_udp

        return open_udp(uri)

    def dofbot_i2c(uri: DeviceUri) -> Arm:
        from hal.dofbot.driver import open_i2c

        return open_i2c(uri)

    def dofbot_serial(uri: DeviceUri) -> Arm:
        from hal.dofbot.driver import open_serial as open_dofbot_serial

        return open_dofbot_serial(uri)

    def fake(uri: DeviceUri) -> Arm:
        from hal.fake import open_fake

        return open_fake(uri)

    def recorded(uri: DeviceUri):
        from hal.camera import open_recorded

        return open_recorded(uri)

    def opencv(uri: DeviceUri):
        from hal.camera import open_opencv

        return open_opencv(uri)

    def sim(uri: DeviceUri):
        from hal.simcam import open_sim
        from hal.simworld import existing_world

        world = existing_world(uri.target) if uri.target and not uri.options else None
        return world.camera if world is not None else open_sim(uri)

    def sim_arm(uri: DeviceUri) -> Arm:
        from hal.simworld import open_world

        uri.options_as({})
        if not uri.target:
            raise UriError(f"{uri.raw}: no scene file given (sim://scene.yaml)")
        return open_world(uri.target).arm

    register_camera("recorded", recorded)
    register_camera("sim", sim)
    register_camera("opencv", opencv)
    register_arm("dobot+serial", dobot_serial)
    register_arm("dobot+udp", dobot_udp)
    register_arm("dofbot+i2c", dofbot_i2c)
    register_arm("dofbot+serial", dofbot_serial)
    register_arm("fake", fake)
    register_arm("sim", sim_arm)


_builtin_backends()


def open_arm(uri: str, clock: Clock | None = None) -> Arm:
    """Open the arm named by ``uri`` (see the module docstring). ``clock`` overrides the backend's
    time source (tests pass a ``ManualClock``)."""
    factory, parsed = arm_factory(uri)
    arm = factory(parsed)
    if clock is not None:
        arm.clock = clock
    return arm


def open_camera(uri: str):
    """Open the camera named by ``uri``; backends register themselves with ``register_camera``."""
    factory, parsed = camera_factory(uri)
    return factory(parsed)
