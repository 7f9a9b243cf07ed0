"""Machine configuration files (YAML) → the configuration dataclasses, and ``ConfigError``, the
error for a configuration that cannot be used (a ``ValueError``: the command line prints it as
one line and exits 1).

A pick-and-place configuration file (``load_pick_config``)::

    version: 1
    pick:                      # armsm.plan.PickConfig fields
      drop_tags: {red: 3, black: 2, white: 1}
      brick_height_mm: 15
      brick_size_mm: [30, 15]  # one brick's footprint; null: no size check
      approach_mm: 40
    perceive_frames: 5         # armsm.pick.PickMachineConfig fields
    min_seen: 3
    motion_margin_s: 10
    bricks:                    # vision.bricks config (config_from_dict), optional
      ...

A track-and-grasp configuration file (``load_track_config``): ``version: 1`` and top-level
``armsm.trackconfig.TrackConfig`` fields with plain values (numbers, lists, strings), applied
over the seed's preset (or the simulator's variant of it)::

    version: 1
    settle_s: 0.3
    distance_mm: [180, 300]
    servo: jacobian

Unknown keys are refused with their names, so a typo is not silently ignored. The dataclass
modules are imported where they are used: ``armsm.trackconfig`` raises ``ConfigError`` too.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from armsm.pick import PickMachineConfig
    from armsm.trackconfig import TrackConfig

CONFIG_VERSION = 1


class ConfigError(ValueError):
    """A machine configuration (file or values) that cannot be used: unreadable, another
    version, unknown keys, or values out of range; the message names the file or field."""


def read_config_file(path: str | Path) -> dict:
    """The YAML mapping in the configuration file ``path`` (an empty file: ``{}``);
    ``ConfigError`` naming the file when it cannot be read, is not YAML or not a mapping."""
    import yaml

    try:
        doc = yaml.safe_load(Path(path).read_text())
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text (YAML) file") from None
    except (yaml.YAMLError, RecursionError) as exc:
        raise ConfigError(f"{path}: not valid YAML ({' '.join(str(exc).split())})") from None
    if doc is None:
        return {}
    if not isinstance(doc, dict):
        raise ConfigError(f"{path}: not a YAML mapping")
    return doc


def _version(doc: dict, where: str) -> dict:
    """``doc`` without its ``version`` key, which must be ``CONFIG_VERSION`` (or absent)."""
    doc = dict(doc)
    version = doc.pop("version", CONFIG_VERSION)
    if version != CONFIG_VERSION:
        raise ConfigError(f"{where}: version {version!r}, this armsm reads version "
                          f"{CONFIG_VERSION}")
    return doc


def _fields(cls: type, doc: dict, where: str, exclude: frozenset[str] = frozenset()) -> dict:
    names = {f.name for f in dataclasses.fields(cls)} - exclude
    unknown = sorted(set(doc) - names)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)} "
                          f"(allowed: {', '.join(sorted(names))})")
    return dict(doc)


def _is_number(v: object) -> bool:
    """A finite number (not a boolean, not an integer too large for a float)."""
    import math

    if not isinstance(v, (int, float)) or isinstance(v, bool):
        return False
    try:
        return math.isfinite(float(v))
    except OverflowError:
        return False


def _check_value(v: object, kind: str, name: str, where: str) -> None:
    """``ConfigError`` unless ``v`` fits the dataclass field type ``kind`` (its annotation):
    numbers finite (counts ``*_frames`` >= 1, other integers and times ``*_s`` >= 0), booleans,
    strings, lists of numbers of the field's length, mappings of numbers."""
    kind = kind.replace(" ", "")
    optional = kind.endswith("|None")
    kind = kind.removesuffix("|None")
    if v is None and optional:
        return
    bad = None
    if kind == "bool":
        bad = None if isinstance(v, bool) else "true or false"
    elif kind == "int":
        low = 1 if name.endswith(("_frames", "_seen")) else 0
        if isinstance(v, bool) or not isinstance(v, int) or not low <= v <= 1_000_000:
            bad = f"an integer from {low} to 1000000"
    elif kind == "float":
        if not _is_number(v) or (name.endswith("_s") and v < 0):
            bad = "a finite number" + (" >= 0" if name.endswith("_s") else "")
    elif kind == "str":
        bad = None if isinstance(v, str) else "a string"
    elif kind.startswith("tuple["):
        parts = kind[6:-1].split(",")
        n = None if parts[-1] == "..." else len(parts)
        if not isinstance(v, (list, tuple)) or (n is not None and len(v) != n) \
                or not all(_is_number(x) for x in v):
            bad = f"a list of {n or 'some'} finite numbers"
    elif kind.startswith("dict[str,"):
        ints = kind.endswith("int]")
        if not isinstance(v, dict) or not all(
                _is_number(x) and x >= 0 and (isinstance(x, int) or not ints)
                for x in v.values()):
            bad = f"a mapping of names to {'integers' if ints else 'finite numbers'} >= 0"
    elif kind == "dict":
        bad = None if isinstance(v, dict) else "a mapping"
    if bad is None and kind == "float" and name in _POSITIVE and not v > 0:
        bad = "a finite number > 0"
    if bad is None and kind == "float" and name in _NON_NEGATIVE and not v >= 0:
        bad = "a finite number >= 0"
    if bad is None and name.endswith("_mode"):
        from hal.arm import MOVE_MODES

        if v not in MOVE_MODES:
            bad = f"one of {', '.join(MOVE_MODES)}"
    if bad:
        raise ConfigError(f"{where}: {name} must be {bad}, not {v!r}")


#: pick-and-place lengths (mm) that must be > 0, and >= 0
_POSITIVE = frozenset({"cluster_mm", "brick_height_mm", "approach_mm"})
_NON_NEGATIVE = frozenset({"grip_depth_mm", "release_clearance_mm", "size_tolerance_mm"})


def _check_values(cls: type, doc: dict, where: str, skip: frozenset[str] = frozenset()) -> None:
    """Every value of ``doc`` checked against its field of the dataclass ``cls``."""
    for f in dataclasses.fields(cls):
        if f.name in doc and f.name not in skip:
            _check_value(doc[f.name], str(f.type), f.name, where)


def pick_config_from_dict(doc: dict, where: str = "config") -> PickMachineConfig:
    """Validate a pick-and-place configuration document; ``ConfigError`` says what is wrong."""
    from armsm.pick import PickMachineConfig
    from armsm.plan import PickConfig

    if not isinstance(doc, dict):
        raise ConfigError(f"{where}: not a YAML mapping")
    kw = _fields(PickMachineConfig, _version(doc, where), where)
    if "vision" in kw:
        raise ConfigError(f"{where}: 'vision' settings are not configurable from a file yet")
    _check_values(PickMachineConfig, kw, where, frozenset({"pick", "bricks", "vision"}))
    if not isinstance(kw.get("pick") or {}, dict):
        raise ConfigError(f"{where}: pick must be a mapping of PickConfig fields")
    if not isinstance(kw.get("bricks", {}), dict):
        raise ConfigError(f"{where}: bricks must be a mapping (vision.bricks config)")
    try:
        if "pick" in kw:
            pick = _fields(PickConfig, kw["pick"] or {}, f"{where} (pick)")
            _check_values(PickConfig, pick, f"{where} (pick)", frozenset({"brick_size_mm"}))
            if "drop_tags" in pick:
                pick["drop_tags"] = {str(k): int(v) for k, v in pick["drop_tags"].items()}
            if pick.get("brick_size_mm") is not None:
                size = pick["brick_size_mm"]
                if not isinstance(size, list) or len(size) != 2 \
                        or not all(_is_number(v) and v > 0 for v in size):
                    raise ValueError(f"pick.brick_size_mm must be [length, width] mm or null, "
                                     f"got {size!r}")
                pick["brick_size_mm"] = (float(size[0]), float(size[1]))
            kw["pick"] = PickConfig(**pick)
        if "bricks" in kw:
            from vision.bricks import config_from_dict

            kw["bricks"] = config_from_dict(kw["bricks"])
        return PickMachineConfig(**kw)
    except ConfigError:
        raise  # already names where (an unknown key under pick)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from None


def load_pick_config(path: str | Path) -> PickMachineConfig:
    """Read a pick-and-place configuration file (``ConfigError`` naming the file)."""
    return pick_config_from_dict(read_config_file(path), str(path))


#: ``TrackConfig`` fields a track configuration file cannot set (not plain values)
TRACK_FILE_EXCLUDED = frozenset({"pid_x", "pid_y", "mapping", "vision", "timeouts"})


def track_config_from_dict(doc: dict, where: str = "config",
                           simulator: bool = False) -> TrackConfig:
    """Validate a track-and-grasp configuration document: top-level ``TrackConfig`` fields
    (lists become tuples) over the seed's preset, or ``sim_config``'s with ``simulator``;
    ``ConfigError`` says what is wrong."""
    from armsm.trackconfig import TrackConfig, sim_config

    if not isinstance(doc, dict):
        raise ConfigError(f"{where}: not a YAML mapping")
    doc = _fields(TrackConfig, _version(doc, where), where, TRACK_FILE_EXCLUDED)
    _check_values(TrackConfig, doc, where)
    kw = {k: tuple(v) if isinstance(v, list) else v for k, v in doc.items()}
    try:
        return sim_config(**kw) if simulator else TrackConfig.from_preset(**kw)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from None


def load_track_config(path: str | Path | None, simulator: bool = False) -> TrackConfig:
    """The track-and-grasp configuration: the seed's preset (``simulator``: its variant for
    the wrist-camera simulator, ``sim_config``), then the top-level ``TrackConfig`` fields of
    the YAML file ``path`` when given (``ConfigError`` naming the file)."""
    if path is None:
        from armsm.trackconfig import TrackConfig, sim_config

        return sim_config() if simulator else TrackConfig.from_preset()
    return track_config_from_dict(read_config_file(path), str(path), simulator)
