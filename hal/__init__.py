"""Hardware abstraction layer: the only package that knows wire formats and devices.

``open_arm(uri)`` and ``open_camera(uri)`` choose a backend from a URI, as pyserial's
``serial_for_url`` does::

    dobot+serial:///dev/ttyUSB0?baud=115200     Dobot Magician over USB serial (any pyserial URL
    dobot+serial://socket://127.0.0.1:7777      works after ``dobot+serial://``: socket://, spy://)
    dobot+udp://192.168.4.1:8899                Dobot Magician WiFi module (UDP)
    fake://?model=magician                      in-memory arm that records every command

    recorded://DIR?speed=max|recorded           replays a recording (colour, depth, truth)
    opencv://0?width=640&height=480             a camera through OpenCV's VideoCapture
    sim://SCENE.yaml?frames=N                   renders a scene (tags, bricks) with ground truth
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

        return open_sim(uri)

    register_camera("recorded", recorded)
    register_camera("sim", sim)
    register_camera("opencv", opencv)
    register_arm("dobot+serial", dobot_serial)
    register_arm("dobot+udp", dobot_udp)
    register_arm("fake", fake)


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
