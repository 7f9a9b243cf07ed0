"""Device URI parsing and the backend registry."""

from __future__ import annotations

import pytest

import hal
from hal.uri import parse_bool, parse_uri, register_arm


def test_parse_plain_and_nested_urls():
    u = parse_uri("dobot+serial:///dev/ttyUSB0?baud=115200&timeout=0.5")
    assert (u.scheme, u.target) == ("dobot+serial", "/dev/ttyUSB0")
    assert u.options == {"baud": "115200", "timeout": "0.5"}
    u = parse_uri("dobot+serial://socket://127.0.0.1:7777")
    assert u.target == "socket://127.0.0.1:7777" and u.options == {}
    u = parse_uri("DOBOT+UDP://192.168.4.1:8899")
    assert u.scheme == "dobot+udp" and u.target == "192.168.4.1:8899"


@pytest.mark.parametrize("bad", ["", "fake", "://x", "fake://?a", 42])
def test_parse_rejects(bad):
    with pytest.raises(hal.UriError):
        parse_uri(bad)


def test_option_conversion_errors_name_the_option():
    u = parse_uri("fake://?speed=fast")
    with pytest.raises(hal.UriError, match="speed='fast'"):
        u.options_as({"speed": float})
    with pytest.raises(hal.UriError, match="unknown option"):
        parse_uri("fake://?x=1").options_as({"speed": float})


def test_parse_bool():
    assert parse_bool("Yes") and not parse_bool("0")
    with pytest.raises(ValueError):
        parse_bool("maybe")


def test_registry_is_extensible():
    seen = []
    register_arm("test-arm", lambda uri: seen.append(uri) or hal.open_arm("fake://"))
    arm = hal.open_arm("test-arm://x?y=1")
    assert isinstance(arm, hal.Arm) and seen[0].options == {"y": "1"}


def test_open_camera_unknown_scheme():
    with pytest.raises(hal.UriError, match="unknown camera scheme"):
        hal.open_camera("nope://0")
