"""Machine configuration files (``armsm.config``): the pick and track loaders, and every way a
file can be wrong raised as ``ConfigError`` (a ``ValueError``: the command line prints one line
and exits 1) naming the file and what is wrong."""

from __future__ import annotations

import pytest

from armsm.config import ConfigError, load_pick_config, load_track_config
from armsm.trackconfig import SIM_FOLLOW, TrackConfig, sim_config


def _write(tmp_path, text, name="config.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_pick_config_file_sets_fields(tmp_path):
    path = _write(tmp_path, "version: 1\nperceive_frames: 7\npick:\n  drop_tags: {red: 5}\n"
                            "  brick_size_mm: [32, 16]\n")
    cfg = load_pick_config(path)
    assert cfg.perceive_frames == 7 and cfg.pick.drop_tags == {"red": 5}
    assert cfg.pick.brick_size_mm == (32.0, 16.0)
    assert load_pick_config(_write(tmp_path, "", "empty.yaml")).perceive_frames == 5


@pytest.mark.parametrize(("text", "message"), [
    ("perceive_frame: 3\n", "unknown key(s) perceive_frame"),
    ("pick: {drop_tag: {red: 1}}\n", "(pick): unknown key(s) drop_tag"),
    ("version: 2\n", "version 2, this armsm reads version 1"),
    ("- 1\n- 2\n", "not a YAML mapping"),
    ("pick: {brick_size_mm: 30}\n", "brick_size_mm must be [length, width]"),
    ("vision: {}\n", "'vision' settings are not configurable"),
    ("perceive_frames: [1\n", "not valid YAML"),
])
def test_bad_pick_config_files_are_config_errors(tmp_path, text, message):
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_pick_config(path)
    assert message in str(err.value) and str(err.value).startswith(str(path))


def test_missing_config_file_is_a_config_error(tmp_path):
    for load in (load_pick_config, lambda p: load_track_config(p, simulator=True)):
        with pytest.raises(ConfigError, match="cannot read"):
            load(tmp_path / "nope.yaml")


def test_track_config_file_over_the_preset_or_the_simulator(tmp_path):
    assert load_track_config(None) == TrackConfig.from_preset()
    assert load_track_config(None, simulator=True) == sim_config()
    path = _write(tmp_path, "version: 1\nsettle_s: 0.4\ndistance_mm: [170, 290]\n")
    sim = load_track_config(path, simulator=True)
    assert sim.settle_s == 0.4 and sim.distance_mm == (170, 290) and sim.follow == SIM_FOLLOW
    real = load_track_config(path)
    assert real.settle_s == 0.4 and real.follow == TrackConfig.from_preset().follow


@pytest.mark.parametrize(("text", "message"), [
    ("settle: 0.3\n", "unknown key(s) settle"),
    ("vision: {}\n", "unknown key(s) vision"),  # not a plain value: not settable from a file
    ("version: 3\n", "version 3"),
    ("[1, 2]\n", "not a YAML mapping"),
    ("servo: magic\n", "servo must be 'jacobian' or 'pid'"),
    ("distance_mm: [300, 180]\n", "distance_mm must be (min, max)"),
])
def test_bad_track_config_files_are_config_errors(tmp_path, text, message):
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_track_config(path, simulator=True)
    assert message in str(err.value) and str(err.value).startswith(str(path))
