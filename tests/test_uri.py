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


def test_the_builtin_table_names_a_factory_for_every_scheme():
    from hal.uri import BUILTIN_ARMS, BUILTIN_CAMERAS, load_ref

    assert set(BUILTIN_ARMS) == {"dobot+serial", "dobot+udp", "dofbot+i2c", "dofbot+serial",
                                 "fake", "sim"}
    assert set(BUILTIN_CAMERAS) == {"opencv", "recorded", "sim", "mcap"}
    for ref in (*BUILTIN_ARMS.values(), *BUILTIN_CAMERAS.values()):
        assert callable(load_ref(ref)), ref
    listed = hal.backends("arm")
    assert {s: b.source for s, b in listed.items() if s in BUILTIN_ARMS} == {
        s: "built-in" for s in BUILTIN_ARMS}
    assert listed["fake"].ref == "hal.fake:open_fake"
    with pytest.raises(ValueError, match="arm' or 'camera"):
        hal.backends("gripper")


def test_unknown_arm_scheme_lists_the_known_ones():
    with pytest.raises(hal.UriError, match="unknown arm scheme 'warp'") as info:
        hal.open_arm("warp://9")
    for scheme in ("dobot+serial://", "dobot+udp://", "dofbot+i2c://", "dofbot+serial://",
                   "fake://", "sim://"):
        assert scheme in str(info.value)


def test_registered_factories_come_before_the_builtins_and_bad_schemes_are_refused():
    from hal.uri import ARMS

    mine = hal.open_arm("fake://?model=dofbot")
    ARMS.register("Fake", lambda uri: mine)  # overrides the built-in (scheme case-insensitive)
    try:
        assert hal.open_arm("fake://") is mine
        assert hal.backends("arm")["fake"].source == "registered"
    finally:
        del ARMS.registered["fake"]
    assert hal.open_arm("fake://").model == "fake-magician"
    for bad in ("", "a://b", "x?y"):
        with pytest.raises(hal.UriError, match="not a URI scheme"):
            register_arm(bad, lambda uri: None)
    with pytest.raises(TypeError, match="not callable"):
        register_arm("ok", "hal.fake:open_fake")


def test_import_hal_stays_cheap_and_backends_load_on_first_use():
    import subprocess
    import sys

    heavy = ("numpy", "cv2", "serial", "yaml", "importlib.metadata", "hal.fake", "hal.camera",
             "hal.dobot.driver", "hal.dofbot.driver", "hal.simworld")
    code = (f"import sys, json, hal; before = [m for m in {heavy!r} if m in sys.modules]; "
            f"hal.open_arm('fake://'); after = [m for m in {heavy!r} if m in sys.modules]; "
            "print(json.dumps([before, after]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    import json

    before, after = json.loads(out.stdout)
    assert before == []
    assert "hal.fake" in after and "serial" not in after and "cv2" not in after
    assert "importlib.metadata" not in after  # built-ins never look for plugins


@pytest.mark.parametrize("uri", ["dobot+udp://127.0.0.1:1?timeout=inf", "fake://?dwell=nan",
                                 "fake://?speed=1e999", "dobot+udp://127.0.0.1:1?dwell=-inf"])
def test_an_option_that_is_not_a_finite_number_is_refused_by_name(uri):
    """``?timeout=inf`` would never time out, ``?dwell=inf`` never finish a grip: refused
    before anything opens."""
    with pytest.raises(hal.UriError, match="is not a finite number"):
        hal.open_arm(uri)
