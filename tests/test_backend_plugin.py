"""Backends from other packages: entry points in the groups ``armsm.arms`` / ``armsm.cameras``.

Each test writes a tiny installed distribution into ``tmp_path`` (a package and its
``.dist-info`` with ``METADATA`` and ``entry_points.txt``, what ``pip install`` leaves behind)
and runs a fresh interpreter with it on ``PYTHONPATH``, so ``importlib.metadata`` finds it the
way it finds any installed plugin, and this process's plugin cache stays clean.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

PLUGIN = '''
"""so100plugin: an SO-100 arm backend for armsm (here: the fake Magician under another name)."""
from hal.fake import FakeArm


class So100Arm(FakeArm):
    model = "so100"


def open_arm(uri):
    arm = So100Arm()
    arm.port = uri.target
    arm.options = dict(uri.options)
    return arm


def open_broken(uri):
    raise RuntimeError("the servo bus exploded")


def open_not_an_arm(uri):
    return "an arm, honest"


class Eye:
    def __init__(self, uri):
        self.uri = uri.raw

    def read(self):
        return None


def open_camera(uri):
    return Eye(uri)
'''


def _install(root: Path, name: str, version: str, entry_points: str, module: str = "") -> None:
    """Write the distribution ``name`` (its package from ``module``, if given) under ``root``."""
    if module:
        pkg = root / name
        pkg.mkdir()
        (pkg / "__init__.py").write_text(module)
    info = root / f"{name}-{version}.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    (info / "entry_points.txt").write_text(textwrap.dedent(entry_points))


def _run(root: Path, code: str) -> dict:
    env = {**os.environ, "PYTHONPATH": str(root)}
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                         text=True, timeout=60, env=env)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_an_arm_backend_from_another_package_through_its_entry_point(tmp_path):
    _install(tmp_path, "so100plugin", "0.1", """
        [armsm.arms]
        so100+serial = so100plugin:open_arm
        fake = so100plugin:open_arm

        [armsm.cameras]
        eye = so100plugin:open_camera
    """, PLUGIN)
    got = _run(tmp_path, """
        import json, sys
        import hal
        loaded_early = "so100plugin" in sys.modules
        arm = hal.open_arm("so100+serial:///dev/ttyX?baud=1000000")
        out = {"loaded_early": loaded_early, "type": type(arm).__name__, "model": arm.info().model,
               "port": arm.port, "options": arm.options, "is_arm": isinstance(arm, hal.Arm)}
        m = arm.move_to(200, 0, 50)
        arm.wait(m)
        out["done"] = arm.is_done(m)
        out["source"] = hal.backends("arm")["so100+serial"].source
        out["fake"] = type(hal.open_arm("fake://")).__name__  # a plugin cannot shadow a built-in
        out["camera"] = hal.open_camera("eye://front?fps=30").uri
        try:
            hal.open_arm("nope://x")
        except hal.UriError as exc:
            out["unknown"] = str(exc)
        print(json.dumps(out))
    """)
    assert got["loaded_early"] is False  # imported on first use, not by ``import hal``
    assert (got["type"], got["model"], got["is_arm"]) == ("So100Arm", "so100", True)
    assert got["port"] == "/dev/ttyX" and got["options"] == {"baud": "1000000"}
    assert got["done"] is True
    assert got["source"] == "plugin so100plugin 0.1"
    assert got["fake"] == "FakeArm"
    assert got["camera"] == "eye://front?fps=30"
    unknown = got["unknown"]
    assert "unknown arm scheme 'nope'" in unknown
    assert "so100+serial://" in unknown and "so100plugin" in unknown
    for builtin in ("dobot+serial://", "dobot+udp://", "dofbot+i2c://", "dofbot+serial://",
                    "fake://", "sim://"):
        assert builtin in unknown


def test_a_broken_plugin_is_a_clear_uri_error_and_breaks_nothing_else(tmp_path):
    _install(tmp_path, "so100plugin", "0.1", """
        [armsm.arms]
        so100+serial = so100plugin:open_arm
        exploding = so100plugin:open_broken
        liar = so100plugin:open_not_an_arm
        gone = so100plugin:no_such_function
    """, PLUGIN)
    _install(tmp_path, "brokenplugin", "2.0", """
        [armsm.arms]
        broken+x = no_such_module_armsm_test:open_arm
    """)
    got = _run(tmp_path, """
        import json
        import hal
        out = {}
        for uri in ("broken+x://a", "gone://a", "exploding://a", "liar://a"):
            try:
                hal.open_arm(uri)
                out[uri] = None
            except hal.UriError as exc:
                out[uri] = str(exc)
            except Exception as exc:
                out[uri] = "NOT A UriError: " + repr(exc)
        out["fake"] = hal.open_arm("fake://").info().model
        out["so100"] = hal.open_arm("so100+serial:///dev/ttyX").info().model
        print(json.dumps(out))
    """)
    broken = got["broken+x://a"]
    assert broken and "broken+x" in broken and "brokenplugin 2.0" in broken
    assert "no_such_module_armsm_test" in broken and "ModuleNotFoundError" in broken
    assert "gone" in got["gone://a"] and "no_such_function" in got["gone://a"]
    assert "exploding" in got["exploding://a"] and "the servo bus exploded" in got["exploding://a"]
    assert "so100plugin 0.1" in got["exploding://a"]
    assert "liar" in got["liar://a"] and "returned str, not an arm" in got["liar://a"]
    assert got["fake"] == "fake-magician" and got["so100"] == "so100"
