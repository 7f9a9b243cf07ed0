"""The import layering of the architecture picture, checked on the source with ``ast``.

Data flows camera → vision → calibration → state machine → arm (README "Architecture"):

* ``vision/`` imports none of our packages;
* ``hal/`` imports no ``calib``, ``armsm`` or ``cli``, and ``vision`` only in its simulators
  (``hal/simworld.py``, ``hal/simtrack.py``, ``hal/simcam.py``);
* ``calib/`` imports no machine: no ``armsm``, no ``cli``;
* nothing but ``cli/`` imports ``cli``;
* no private name (``_name``) is imported from, or read as an attribute of, another of our
  modules — in the packages and in ``tests/`` and ``benchmarks/``.

Every import counts: module level and function-local, ``import a.b``, ``from a import b`` and
relative imports (resolved against the importing module's package).
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("armsm", "hal", "vision", "calib", "cli")
SCRIPT_DIRS = ("tests", "benchmarks")
HAL_SIMULATORS = ("hal/simworld.py", "hal/simtrack.py", "hal/simcam.py")
FORBIDDEN = {
    "vision": {"armsm", "hal", "calib", "cli"},
    "hal": {"calib", "armsm", "cli"},
    "calib": {"armsm", "cli"},
    "armsm": {"cli"},
}
#: private names tests and benchmarks may still use (none)
SCRIPT_PRIVATE_ALLOWED: set[str] = set()


@dataclass(frozen=True)
class Import:
    """One imported module (``module``) or name from it (``name``), at ``file:line``."""

    file: str
    line: int
    module: str
    name: str | None = None

    @property
    def top(self) -> str:
        return self.module.split(".")[0]

    def __str__(self) -> str:
        what = f"from {self.module} import {self.name}" if self.name else f"import {self.module}"
        return f"{self.file}:{self.line}: {what}"


def module_name(path: Path) -> str:
    """``hal/dobot/driver.py`` -> ``hal.dobot.driver``; a package's ``__init__.py`` -> its
    package; a test or benchmark script -> its path as dots."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


@cache
def our_modules() -> frozenset[str]:
    """Every module and package of ours, by dotted name."""
    return frozenset(module_name(p) for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


def source_files(dirs: tuple[str, ...]) -> list[Path]:
    return sorted(p for d in dirs for p in (ROOT / d).rglob("*.py"))


def resolve(node: ast.ImportFrom, importer: str, is_package: bool) -> str:
    """The absolute module of ``from ... import``, relative levels resolved."""
    if not node.level:
        return node.module or ""
    base = importer.split(".") if is_package else importer.split(".")[:-1]
    if node.level > 1:
        base = base[: len(base) - (node.level - 1)]
    return ".".join([*base, *([node.module] if node.module else [])])


def imports_of(tree: ast.AST, path: Path) -> list[Import]:
    """Every import in ``tree`` (all scopes). ``from pkg import sub`` where ``pkg.sub`` is one
    of our modules is recorded as an import of module ``pkg.sub``."""
    rel, me = path.relative_to(ROOT).as_posix(), module_name(path)
    out: list[Import] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [Import(rel, node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            mod = resolve(node, me, path.name == "__init__.py")
            for a in node.names:
                sub = f"{mod}.{a.name}" if mod else a.name
                out.append(Import(rel, node.lineno, sub) if sub in our_modules()
                           else Import(rel, node.lineno, mod, a.name))
    return out


@cache
def parsed(path: Path) -> ast.AST:
    return ast.parse(path.read_text(), filename=str(path))


def is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def module_aliases(tree: ast.AST) -> dict[str, str]:
    """Local names bound to one of our modules: ``import a.b`` binds ``a``, ``import a.b as
    m`` binds ``m``, ``from a import b`` binds ``b`` when ``a.b`` is a module. Scopes are
    merged (a shadowing local of the same name is rare enough to ignore)."""
    names: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] in PACKAGES:
                    names[a.asname or a.name.split(".")[0]] = a.name if a.asname else \
                        a.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            for a in node.names:
                if f"{node.module}.{a.name}" in our_modules():
                    names[a.asname or a.name] = f"{node.module}.{a.name}"
    return names


def private_attribute_reads(tree: ast.AST, path: Path) -> list[Import]:
    """``mod._name`` (also ``pkg.mod._name``) where ``mod`` is a name bound to one of our
    modules, recorded as ``Import(module=mod, name=_name)``."""
    rel, aliases = path.relative_to(ROOT).as_posix(), module_aliases(tree)
    out = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Attribute):
            continue
        chain, base = [node.attr], node.value
        while isinstance(base, ast.Attribute):
            chain.append(base.attr)
            base = base.value
        if not isinstance(base, ast.Name) or base.id not in aliases:
            continue
        chain.reverse()
        mod = aliases[base.id]
        for attr in chain:  # walk through submodules to the first non-module attribute
            if f"{mod}.{attr}" in our_modules():
                mod = f"{mod}.{attr}"
                continue
            if is_private(attr) and node.attr == attr:
                out.append(Import(rel, node.lineno, mod, attr))
            break
    return out


def package_imports() -> list[Import]:
    return [i for p in source_files(PACKAGES) for i in imports_of(parsed(p), p)]


# ---------------------------------------------------------------------------------------------
# The rules
# ---------------------------------------------------------------------------------------------
def layer_violations(imports: list[Import]) -> list[str]:
    """The imports that break the package rules, each as ``file:line: import ...  (why)``."""
    bad = []
    for i in imports:
        pkg = i.file.split("/")[0]
        if i.top in FORBIDDEN.get(pkg, set()):
            bad.append(f"{i}  ({pkg}/ must not import {i.top})")
        elif pkg == "hal" and i.top == "vision" and i.file not in HAL_SIMULATORS:
            bad.append(f"{i}  (only hal's simulators {', '.join(HAL_SIMULATORS)} import vision)")
    return bad


def private_violations(imports: list[Import], allowed: set[str] = frozenset()) -> list[str]:
    """Imports (or attribute reads) of a private name of another of our modules."""
    bad = []
    for i in imports:
        if i.top not in PACKAGES:
            continue
        importer = module_name(ROOT / i.file)
        names = [i.name] if i.name else []
        path = i.module.split(".") + names
        private = [n for n in path if is_private(n)]
        if private and i.module != importer and ".".join(path) not in allowed:
            bad.append(f"{i}  (private name {private[0]!r} of another module)")
    return bad


def test_packages_follow_the_layers():
    imports = package_imports()
    assert len(imports) > 200, "the scan found too few imports to be looking at the packages"
    bad = layer_violations(imports)
    assert not bad, "imports against the architecture:\n" + "\n".join(bad)


def test_no_private_names_across_package_modules():
    files = source_files(PACKAGES)
    found = [i for p in files for i in imports_of(parsed(p), p) + private_attribute_reads(
        parsed(p), p)]
    bad = private_violations(found)
    assert not bad, "private names used across modules:\n" + "\n".join(bad)


def test_no_private_names_in_tests_and_benchmarks():
    files = [p for p in source_files(SCRIPT_DIRS) if p.resolve() != Path(__file__).resolve()]
    found = [i for p in files for i in imports_of(parsed(p), p) + private_attribute_reads(
        parsed(p), p)]
    bad = private_violations(found, SCRIPT_PRIVATE_ALLOWED)
    assert not bad, "private names of our modules used by tests/benchmarks:\n" + "\n".join(bad)


# ---------------------------------------------------------------------------------------------
# The checker itself catches what it should
# ---------------------------------------------------------------------------------------------
def scan(source: str, rel: str) -> list[Import]:
    path = ROOT / rel
    tree = ast.parse(source)
    return imports_of(tree, path) + private_attribute_reads(tree, path)


@pytest.mark.parametrize(("rel", "source", "needle"), [
    ("hal/camera.py", "from calib.files import load_camera\n", "hal/ must not import calib"),
    ("hal/camera.py", "def f():\n    import calib.files\n", "hal/camera.py:2: import calib"),
    ("hal/dobot/driver.py", "from ...calib import files\n", "import calib.files"),
    ("hal/dobot/driver.py", "from vision.render import Tag\n", "only hal's simulators"),
    ("vision/detect.py", "from hal import HalError\n", "vision/ must not import hal"),
    ("vision/detect.py", "from .. import hal\n", "vision/ must not import hal"),
    ("calib/table.py", "from armsm.core import Event\n", "calib/ must not import armsm"),
    ("armsm/pick.py", "from cli.pick import pick\n", "armsm/ must not import cli"),
    ("hal/fake.py", "import cli.main\n", "hal/ must not import cli"),
])
def test_layer_check_catches(rel, source, needle):
    bad = layer_violations(scan(source, rel))
    assert any(needle in b for b in bad), bad


def test_layer_check_allows():
    ok = ("from hal.errors import HalError\nimport numpy\nfrom . import uri\n"
          "from vision.render import Tag\n")
    assert layer_violations(scan(ok, "hal/simcam.py")) == []
    assert layer_violations(scan("from hal import open_arm\nfrom cli import main\n",
                                 "cli/pick.py")) == []


@pytest.mark.parametrize(("rel", "source"), [
    ("armsm/bus/link.py", "from armsm.core import _jsonable\n"),
    ("armsm/bus/link.py", "from ..core import _jsonable\n"),
    ("vision/boards.py", "import vision.render\nx = vision.render._rays_cached\n"),
    ("vision/boards.py", "from vision import render as r\nx = r._rays_cached(1)\n"),
    ("tests/test_x.py", "from armsm import core\ncore._jsonable(1)\n"),
    ("tests/test_x.py", "from cli.pick import _other\n"),
])
def test_private_check_catches(rel, source):
    assert private_violations(scan(source, rel), SCRIPT_PRIVATE_ALLOWED)


def test_private_check_allows():
    own = "from armsm.core import Event\nimport vision.render\nvision.render.__name__\n"
    assert private_violations(scan(own, "armsm/bus/link.py")) == []
    assert private_violations(scan("from vision.render import _x\n", "vision/render.py")) == []
