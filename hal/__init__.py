"""Hardware abstraction layer: the only package that knows wire formats and devices.

``open_arm(uri)`` and ``open_camera(uri)`` choose a backend from a URI, as pyserial's
``serial_for_url`` does::

    dobot+serial:///dev/ttyUSB0?baud=115200     Dobot Magician over USB serial (any pyserial URL
    dobot+serial://socket://127.0.0.1:7777      works after ``dobot+serial://``: socket://, spy://)
    dobot+udp://192.168.4.1:8899                Dobot Magician WiFi module (UDP)
    fake://?model=magician|dofbot               in-memory arm that records every command
                                                (info().model: fake-magician / fake-dofbot)
    dofbot+i2c:///dev/i2c-7?addr=0x15           Yahboom DOFBOT Pro on I2C (needs smbus2: [i2c])
    dofbot+serial:///dev/ttyUSB0                Yahboom DOFBOT SE over serial (any pyserial URL)

    recorded://DIR?speed=max|recorded           replays a recording (colour, depth, truth)
    opencv://0?width=640&height=480             a camera through OpenCV's VideoCapture
    sim://SCENE.yaml?frames=N                   renders a scene (tags, bricks) with ground truth;
                                                as an arm URI: the closed-loop simulator's arm,
                                                and the camera URI then gives its world's camera

The built-in backends are one table, ``hal.uri.BUILTIN_ARMS`` / ``BUILTIN_CAMERAS`` (scheme ->
"module:function", imported on first use); other packages add backends as entry points in the
groups ``armsm.arms`` / ``armsm.cameras`` (see ``hal.uri``), programs with ``register_arm`` /
``register_camera``; ``backends("arm")`` lists them all.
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
from hal.uri import (
    ARM_GROUP,
    CAMERA_GROUP,
    DeviceUri,
    arm_factory,
    backends,
    camera_factory,
    parse_uri,
    refresh_plugins,
    register_arm,
    register_camera,
)

__all__ = [
    "Alarm", "Arm", "ArmInfo", "Motion", "Pose", "Clock", "ManualClock", "SystemClock",
    "AlarmError", "ArmError", "CommandUncertainError", "HalError", "MotionTimeout",
    "NotRespondingError", "NotSupportedError", "ProtocolError", "UnreachableError", "UriError",
    "DeviceUri", "parse_uri", "register_arm", "register_camera", "open_arm", "open_camera",
    "backends", "refresh_plugins", "ARM_GROUP", "CAMERA_GROUP",
]


def open_arm(uri: str, clock: Clock | None = None) -> Arm:
    """Open the arm named by ``uri`` (see the module docstring). ``clock`` overrides the backend's
    time source (tests pass a ``ManualClock``)."""
    factory, parsed = arm_factory(uri)
    arm = factory(parsed)
    if clock is not None:
        arm.clock = clock
    return arm


def open_camera(uri: str):
    """Open the camera named by ``uri`` (see the module docstring)."""
    factory, parsed = camera_factory(uri)
    return factory(parsed)
