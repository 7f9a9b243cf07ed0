"""Reliability of the command line: every bad input a clean refusal, nothing lost.

Hundreds of bad inputs (``tests/reliability_cases.py``: every field of every kind of file
replaced by a bad value or deleted, files truncated at each line, hand-made bad files, broken
recordings, NaN/inf/overflow for every numeric option, outputs that are inputs) run through
``armsm`` in-process, plus a few real subprocesses; each must end with a documented non-zero
exit code, one error line on stderr and no traceback, write no output and leave every input as
it was. Then the pieces: the ``Finite`` option type, the output checks, the lazy log, the
atomic writer's temporaries, the fixture generator's swap, the last-resort error boundary.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import click
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.reliability_cases import (
    ROOT,
    all_cases,
    dump,
    leaves,
    loaders,
    make_base,
    numeric_cases,
    replaced,
    run_case,
    same_file_cases,
    specific_file_cases,
    tally,
)


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    return make_base(tmp_path_factory.mktemp("base"))


def _report(outcomes) -> str:
    bad = [o for o in outcomes if o.problems()]
    return f"{tally(outcomes)}\n" + "\n".join(
        f"{o.case.kind} | {o.case.name} | {o.problems()} | {o.stderr.strip()[-300:]}"
        for o in bad[:20])


def test_hand_made_bad_files_numbers_and_outputs_are_clean_refusals(base, tmp_path):
    b = {**base, "out": tmp_path / "out.yaml"}
    cases = (specific_file_cases(b, tmp_path / "files") + numeric_cases(b)
             + same_file_cases(b))
    assert len(cases) > 300 and all(c.must_fail for c in cases)
    outcomes = [run_case(c) for c in cases]
    assert not [o for o in outcomes if o.problems()], _report(outcomes)
    assert tally(outcomes)["clean errors"] == len(cases)


@pytest.mark.slow
def test_a_sample_of_every_kind_of_bad_input_is_a_clean_refusal(base, tmp_path):
    cases = all_cases(base, tmp_path, sample=50, truncations=8)
    assert len(cases) > 700
    outcomes = [run_case(c) for c in cases]
    figures = tally(outcomes)
    assert figures["tracebacks"] == 0 and figures["files lost"] == 0, _report(outcomes)
    assert not [o for o in outcomes if o.problems()], _report(outcomes)
    # the hand-made bad inputs were all refused, each by its own clean error
    assert figures["clean errors"] >= figures["must fail"]
    # (every field and every truncation, 5000+ cases: python benchmarks/bench_reliability.py)


_values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.integers(), st.integers(10 ** 300),
    st.booleans(), st.none(), st.text(max_size=6),
    st.lists(st.one_of(st.floats(), st.integers(), st.text(max_size=3)), max_size=5),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2))


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture,
                                 HealthCheck.too_slow])
@given(data=st.data())
def test_any_value_in_any_field_is_accepted_or_refused_cleanly(base, tmp_path, data):
    kinds = {"table": base["table"], "seed table": base["seed"], "camera": base["camera"],
             "layout": base["layout"], "scene": base["scene"], "pick config": base["pick"],
             "track config": base["track"]}
    kind = data.draw(st.sampled_from(sorted(kinds)))
    doc = yaml.safe_load(kinds[kind].read_text())
    paths = list(leaves(doc))
    edits = data.draw(st.lists(st.tuples(st.sampled_from(paths), _values), min_size=1,
                               max_size=3))
    for path, value in edits:
        try:
            doc = replaced(doc, path, value)
        except (KeyError, IndexError, TypeError):
            pass  # an earlier edit removed that path
    f = tmp_path / "fuzzed.yaml"
    f.write_text(dump(doc))
    from tests.reliability_cases import Case

    b = {**base, "out": tmp_path / "out.yaml"}
    args_for, accepted_by = loaders(b)[kind]
    o = run_case(Case(kind, str(edits)[:80], [str(a) for a in args_for(f)], inputs=[f],
                      outputs=[b["out"]], must_fail=False, accepted_by=accepted_by))
    assert not o.problems(), (kind, edits, o.problems(), o.stderr)


# ---------------------------------------------------------------------------------------------
# real processes: no traceback on a real stderr
# ---------------------------------------------------------------------------------------------
def _armsm(*args, env=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cli.main", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=60,
                          env={**os.environ, **(env or {})})


@pytest.mark.slow
def test_real_processes_print_one_line_and_no_traceback(base, tmp_path):
    trunc = tmp_path / "t.yaml"
    text = base["table"].read_text()
    trunc.write_text(text[:text.index("residuals:") + 40])
    runs = [
        (_armsm("locate", base["tiny"], "--table", trunc), 1),
        (_armsm("sim", "dobot", "--udp", "70000"), 2),
        (_armsm("arm", "--hal", "fake://?model=dofbot", "buzzer", "1e308"), 1),
        (_armsm("calibrate", "table", base["image"], "--layout", "seed", "--max-residual",
                "nan", "-o", tmp_path / "o.yaml"), 2),
    ]
    for r, code in runs:
        assert r.returncode == code, (r.args, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("armsm: ") and "Traceback" not in \
            r.stderr, (r.args, r.stderr)
    assert not (tmp_path / "o.yaml").exists()


# ---------------------------------------------------------------------------------------------
# the last-resort boundary
# ---------------------------------------------------------------------------------------------
def test_an_unexpected_exception_is_one_line_with_its_own_code(monkeypatch):
    from click.testing import CliRunner

    import hal
    from cli.main import EXIT_INTERNAL, cli

    def broken(*a, **k):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(hal, "open_arm", broken)
    monkeypatch.delenv("ARMSM_DEBUG", raising=False)
    r = CliRunner().invoke(cli, ["arm", "--hal", "fake://", "pose"])
    assert r.exit_code == EXIT_INTERNAL
    assert r.stderr.strip() == ("armsm: internal error: ZeroDivisionError: a bug; please report "
                                "it (ARMSM_DEBUG=1 shows the traceback)")
    monkeypatch.setenv("ARMSM_DEBUG", "1")
    r = CliRunner().invoke(cli, ["arm", "--hal", "fake://", "pose"])
    assert isinstance(r.exception, ZeroDivisionError)  # the traceback, for a developer


def test_usage_errors_are_one_line_and_help_still_works():
    from click.testing import CliRunner

    from cli.main import cli

    r = CliRunner().invoke(cli, ["pick", "--fps", "inf"])
    assert r.exit_code == 2
    assert r.stderr.strip().splitlines() == [
        "armsm: usage error: Invalid value for '--fps': 'inf' is not a finite number "
        "(see 'cli pick --help')"]
    r = CliRunner().invoke(cli, ["pick", "--help"])
    assert r.exit_code == 0 and "--fps" in r.stdout
    r = CliRunner().invoke(cli, [])
    assert "Commands:" in r.output


def test_arm_without_hal_says_it_moves_the_fake_arm():
    from click.testing import CliRunner

    from cli.main import cli

    r = CliRunner().invoke(cli, ["arm", "move", "200", "0", "50"])
    assert r.exit_code == 0 and "no --hal: using the fake arm (fake://)" in r.stderr
    r = CliRunner().invoke(cli, ["arm", "--hal", "fake://", "move", "200", "0", "50"])
    assert r.exit_code == 0 and r.stderr == ""


# ---------------------------------------------------------------------------------------------
# the pieces
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("kw", "good", "bad"), [
    ({}, ["0", "-1e300", "2.5"], ["nan", "inf", "-inf", "1e309", "x", ""]),
    ({"min": 0.1, "max": 1000}, ["0.1", "1000"], ["0.0999", "1000.1", "nan"]),
    ({"min": 0, "min_open": True}, ["1e-9"], ["0", "-0", "-1"]),
])
def test_finite_refuses_nan_inf_overflow_and_out_of_range(kw, good, bad):
    from cli.options import Finite

    t = Finite(**kw)
    for v in good:
        assert math.isfinite(t.convert(v, None, None))
    for v in bad:
        with pytest.raises(click.BadParameter):
            t.convert(v, None, None)


def test_an_output_is_refused_when_it_is_an_input_by_any_name(tmp_path):
    from cli.options import check_outputs

    src = tmp_path / "cam.yaml"
    src.write_text("x")
    (tmp_path / "link.yaml").symlink_to(src)
    os.link(src, tmp_path / "hard.yaml")
    (tmp_path / "rec").mkdir()
    for out in (src, tmp_path / "link.yaml", tmp_path / "hard.yaml",
                tmp_path / "sub" / ".." / "cam.yaml"):
        with pytest.raises(click.UsageError, match="refusing to overwrite"):
            check_outputs({"-o": out}, [src])
    with pytest.raises(click.UsageError):
        check_outputs({"--out": tmp_path / "rec" / "x"}, [tmp_path / "rec"])
    with pytest.raises(click.UsageError, match="is also"):
        check_outputs({"-o": tmp_path / "a", "--log": tmp_path / "a"}, [])
    check_outputs({"-o": tmp_path / "new.yaml", "--log": None}, [src, None])


def test_log_is_not_truncated_when_the_inputs_fail_to_load(base, tmp_path):
    from click.testing import CliRunner

    from cli.main import cli

    log = tmp_path / "old.log"
    log.write_text("yesterday's events\n")
    bad = tmp_path / "bad.yaml"
    bad.write_text("version: 1\nperceive_frames: abc\n")
    for args in (["pick", "--config", bad, "--log", log],
                 ["pick", "--hal", "fake://", "--camera", "recorded:///nonexistent",
                  "--table", base["table"], "--log", log],
                 ["track", "--config", bad, "--log", log]):
        r = CliRunner().invoke(cli, [str(a) for a in args])
        assert r.exit_code == 1, r.output
        assert log.read_text() == "yesterday's events\n"


def test_json_output_is_never_invalid():
    from calib.locate import Located
    from cli.options import to_json

    assert json.loads(to_json({"a": math.nan, "b": [math.inf, 1.5], "c": (1, -math.inf)})) \
        == {"a": None, "b": [None, 1.5], "c": [1, None]}
    track = Located("tag", 1.0, 2.0, 0.0, math.nan, 3.0, 4.0, id=1)
    assert track.as_dict()["yaw_deg"] is None


def test_atomic_writes_keep_the_mode_and_clean_stale_temporaries(tmp_path):
    from hal.atomic import remove_stale_temporaries, write_text_atomic

    target = tmp_path / "cam.yaml"
    target.write_text("old")
    target.chmod(0o640)
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    stale = tmp_path / f".cam.yaml.{dead}.abcd1234.tmp"
    live = tmp_path / f".cam.yaml.{os.getppid()}.abcd1234.tmp"  # a running process's
    other = tmp_path / f".cam.yaml.x.{dead}.abcd1234.tmp"  # another target's
    for p in (stale, live, other):
        p.write_text("half")
    write_text_atomic(target, "new")
    assert target.read_text() == "new" and (target.stat().st_mode & 0o777) == 0o640
    assert not stale.exists() and live.exists() and other.exists()
    assert remove_stale_temporaries(target) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["cam.yaml", live.name, other.name])


# ---------------------------------------------------------------------------------------------
# fixtures/generate.py: nothing deleted before everything is rendered
# ---------------------------------------------------------------------------------------------
def _generator():
    import importlib.util

    spec = importlib.util.spec_from_file_location("fixture_generate",
                                                  ROOT / "fixtures" / "generate.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _tree(p: Path) -> dict:
    return {str(f.relative_to(p)): f.read_bytes() for f in sorted(p.rglob("*")) if f.is_file()}


def _fake_render(scene: Path, out: Path) -> int:
    out.mkdir()
    (out / "meta.json").write_text(f"new {scene.stem}")
    return 1


def test_fixture_generation_swaps_in_only_complete_renders(tmp_path):
    gen = _generator()
    dest = tmp_path / "recorded"
    for name in ("a", "b"):
        (dest / name).mkdir(parents=True)
        (dest / name / "meta.json").write_text(f"old {name}")
    before = _tree(dest)
    scenes = [tmp_path / "a.yaml", tmp_path / "b.yaml"]

    def fails_on_b(scene, out):
        if scene.stem == "b":
            raise ImportError("No module named 'cv2'")
        return _fake_render(scene, out)

    with pytest.raises(ImportError):
        gen.generate(dest, scenes, render_one=fails_on_b, report=lambda line: None)
    assert _tree(dest) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["recorded"]  # no staging left

    gen.generate(dest, scenes, render_one=_fake_render, report=lambda line: None)
    assert _tree(dest) == {"a/meta.json": b"new a", "b/meta.json": b"new b"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["recorded"]


def test_a_failed_swap_puts_the_old_recordings_back(tmp_path, monkeypatch):
    gen = _generator()
    dest, staging = tmp_path / "recorded", tmp_path / "staging"
    for name in ("a", "b"):
        (dest / name).mkdir(parents=True)
        (dest / name / "f").write_text(f"old {name}")
        (staging / name).mkdir(parents=True)
        (staging / name / "f").write_text(f"new {name}")
    real = Path.rename

    def rename(self, target):
        if self == staging / "b":
            raise OSError("disk full")
        return real(self, target)

    monkeypatch.setattr(Path, "rename", rename)
    with pytest.raises(OSError):
        gen.swap_in({"a": staging / "a", "b": staging / "b"}, dest)
    monkeypatch.undo()
    assert _tree(dest) == {"a/f": b"old a", "b/f": b"old b"}


@pytest.mark.slow
def test_generate_without_opencv_leaves_the_fixtures_alone(tmp_path):
    import shutil

    dest = tmp_path / "recorded"
    shutil.copytree(ROOT / "fixtures" / "recorded", dest)
    before = _tree(dest)
    fake = tmp_path / "nocv2"
    fake.mkdir()
    (fake / "cv2.py").write_text("raise ImportError('No module named cv2 (test)')\n")
    r = subprocess.run([sys.executable, str(ROOT / "fixtures" / "generate.py"), "--out",
                        str(dest)], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "PYTHONPATH": str(fake)})
    assert r.returncode == 1 and "left unchanged" in r.stderr and "Traceback" not in r.stderr
    assert _tree(dest) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["nocv2", "recorded"]


# ---------------------------------------------------------------------------------------------
# kill -9 while writing: the old file or the complete new one, never half of one
# ---------------------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("delay_s", [0.9, 1.3, 1.7, 2.2])
def test_kill_9_while_writing_leaves_the_old_file_or_the_new_one(base, tmp_path, delay_s):
    import signal
    import time

    from calib.table import load_table
    from hal.camera import RecordedCamera
    from hal.errors import HalError

    out = tmp_path / "table.yaml"
    out.write_text("old\n")
    rec = tmp_path / "rec"
    procs = [
        subprocess.Popen([sys.executable, "-m", "cli.main", "calibrate", "table",
                          str(base["image"]), "--layout", "seed", "--camera",
                          str(base["camera"]), "-o", str(out)], cwd=ROOT,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
        subprocess.Popen([sys.executable, "-m", "cli.main", "record", "--camera",
                          f"recorded://{base['rec']}", "--out", str(rec)], cwd=ROOT,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
    ]
    time.sleep(delay_s)
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGKILL)
        p.wait(timeout=30)
    if out.read_text() != "old\n":
        assert load_table(out).method == "projective"  # complete, or it would not load
    if rec.exists():
        try:
            cam = RecordedCamera(rec)
        except HalError as exc:  # an unfinished recording is refused, not half-read
            assert "meta.json" in str(exc) or "frames" in str(exc)
        else:
            assert len(cam) == 3
    # the next write cleans whatever temporaries the killed writer left
    from hal.atomic import write_text_atomic

    write_text_atomic(out, "next\n")
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".table.yaml")] == []


# ---------------------------------------------------------------------------------------------
# kill -9 during every other writing command (calibrate table and record: above)
# ---------------------------------------------------------------------------------------------
PNG_END = b"IEND\xaeB`\x82"
MCAP_MAGIC = b"\x89MCAP0\r\n"


def _writers(d: Path, boards: list[Path], *, last: bool = False) -> dict[str, list]:
    """name -> armsm arguments. ``last``: the runs after the kills, to their end (pick with
    nothing to move, so it ends at once)."""
    armcal = f"sim://{ROOT / 'armsm' / 'scenes' / 'armcal.yaml'}"
    pick = (["pick", "--go", "--empty-table"] if last else ["pick", "--go", "--max-time", "4"])
    return {
        "calibrate camera": ["calibrate", "camera", *boards, "--board", "9x6", "--square", "25",
                             "-o", d / "cam.yaml"],
        "calibrate arm": ["calibrate", "arm", "--hal", armcal, "--camera", armcal,
                          "--intrinsics", ROOT / "armsm" / "scenes" / "armcal.camera.yaml",
                          "--tag-dz", "4", "--table-z", "-60", "--grid", "2x2", "--angles",
                          "0,60", "-o", d / "arm.yaml"],
        "sim table": ["sim", "table", "-o", d / "simt.yaml"],
        "graph -o": ["graph", "pick", "--format", "svg", "-o", d / "graph.svg"],
        "print tags": ["print", "tags", "0-4", "--size", "30", "-o", d / "tags.png"],
        "print board": ["print", "board", "--board", "9x6", "--square", "25", "-o",
                        d / "board.pdf"],
        # one pick run writes all three of its outputs: the log, the MCAP and the frames
        "pick --log --record --save-frames": [*pick, "--log", d / "pick.jsonl", "--record",
                                              d / "run.mcap", "--save-frames",
                                              d / "pick-frames"],
        "track --save-frames": ["track", "--max-time", "1" if last else "2", "--save-frames",
                                d / "track-frames"],
    }


def _run_times(d: Path, boards: list[Path]) -> dict[str, float]:
    """name -> seconds each writer takes here, all run at once to their end in ``d`` (as the
    kill rounds run them: on two cores they slow each other down)."""
    import time

    cmds = _writers(d, boards)
    errs = {name: (d / f"stderr-{i}.txt").open("w") for i, name in enumerate(cmds)}
    t0 = time.monotonic()
    procs = {name: subprocess.Popen([sys.executable, "-m", "cli.main", *map(str, args)],
                                    cwd=ROOT, stdout=subprocess.DEVNULL, stderr=errs[name])
             for name, args in cmds.items()}
    took = {}
    while len(took) < len(procs):
        for name, p in procs.items():
            if name not in took and p.poll() is not None:
                took[name] = time.monotonic() - t0
        time.sleep(0.01)
    for name, p in procs.items():
        errs[name].close()
        # pick's and track's runs end at their --max-time (6: gave up, as asked), the others
        # succeed
        assert p.returncode == (6 if name.startswith(("pick", "track")) else 0), (
            name, Path(errs[name].name).read_text())
    return took


def _problems_after_kill(d: Path, old: bytes) -> list[str]:
    """What is wrong with the outputs in ``d``: each single file is absent, the old one or a
    complete valid one; the log holds whole JSON lines only; the MCAP at its final name is
    complete (a killed recording may leave ``run.mcap.part``); every saved frame is a whole
    PNG."""
    import xml.etree.ElementTree as ET

    from mcap.reader import make_reader

    from armsm.record_mcap import read_run
    from calib.table import load_table
    from hal.camerainfo import load_camera

    def check(path: Path, valid) -> str | None:
        if not path.exists():
            return None
        data = path.read_bytes()
        if data == old:
            return None
        try:
            ok = valid(path, data)
        except Exception as exc:  # noqa: BLE001 - any failure to read it is the finding
            return f"{path.name}: not a complete file ({type(exc).__name__}: {exc})"
        return None if ok else f"{path.name}: not a complete file"

    def mcap_ok(path: Path, data: bytes) -> bool:
        with open(path, "rb") as fh:
            summary = make_reader(fh).get_summary()
        return (data.startswith(MCAP_MAGIC) and data.endswith(MCAP_MAGIC)
                and summary is not None and bool(read_run(path).result))

    found = [
        check(d / "cam.yaml", lambda p, _: load_camera(p).width == 640),
        check(d / "arm.yaml", lambda p, _: load_table(p).method == "projective"),
        check(d / "simt.yaml", lambda p, _: load_table(p).method == "projective"),
        check(d / "graph.svg", lambda p, _: ET.parse(p).getroot().tag.endswith("svg")),
        check(d / "tags.png", lambda p, data: data.endswith(PNG_END)),
        check(d / "board.pdf", lambda p, data: data.rstrip().endswith(b"%%EOF")),
        check(d / "run.mcap", mcap_ok),
    ]
    log = d / "pick.jsonl"
    if log.exists() and log.read_bytes() != old:  # a stream: whole lines, each one event
        text = log.read_text()
        if text and not text.endswith("\n"):
            found.append("pick.jsonl: a torn last line")
        for line in text.splitlines():
            try:
                json.loads(line)
            except ValueError:
                found.append(f"pick.jsonl: not a JSON line: {line[:60]!r}")
                break
    for folder in ("pick-frames", "track-frames"):
        for png in sorted((d / folder).glob("*.png")) if (d / folder).exists() else []:
            if not png.read_bytes().endswith(PNG_END):
                found.append(f"{folder}/{png.name}: a truncated PNG")
    return [f for f in found if f]


def _temporaries(d: Path) -> list[str]:
    """Hidden temporaries and ``.part`` files anywhere under ``d``."""
    return sorted(str(p.relative_to(d)) for p in d.rglob("*")
                  if p.name.endswith(".part") or (p.name.startswith(".")
                                                  and p.name.endswith(".tmp")))


@pytest.fixture(scope="module")
def board_images(tmp_path_factory) -> list[Path]:
    import cv2
    import numpy as np

    from tests.test_intrinsics import CAM, POSES, render

    d = tmp_path_factory.mktemp("boards")
    rng = np.random.default_rng(3)
    paths = [d / f"board{i:02d}.png" for i in range(len(POSES))]
    for path, pose in zip(paths, POSES):
        cv2.imwrite(str(path), render(CAM, pose, rng=rng)[0])
    return paths


@pytest.mark.slow
def test_kill_9_during_every_writing_command_leaves_no_truncated_file(board_images, tmp_path):
    """Each writing command, all at once, killed (SIGKILL) at random moments of its run in
    three rounds over the same outputs: every output is absent, the old file or a complete
    one; then each runs again to its end, succeeds and leaves no temporary behind. The kill
    moments are drawn over each command's run as timed on this machine, all at once, in a
    folder of its own before the rounds (machines differ by several times)."""
    import random
    import signal
    import time

    old = b"old\n"
    for name in ("cam.yaml", "arm.yaml", "simt.yaml", "graph.svg", "tags.png", "board.pdf",
                 "run.mcap", "pick.jsonl"):
        (tmp_path / name).write_bytes(old)
    timing = tmp_path / "timing"
    timing.mkdir()
    took = _run_times(timing, board_images)
    rng = random.Random(16)
    killed = 0
    for rnd in range(3):
        cmds = _writers(tmp_path, board_images)
        procs = {}
        for name, args in cmds.items():
            procs[name] = (subprocess.Popen(
                [sys.executable, "-m", "cli.main", *map(str, args)], cwd=ROOT,
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
                time.monotonic() + rng.uniform(0.3, max(0.3, took[name])))
        for _name, (p, at) in sorted(procs.items(), key=lambda kv: kv[1][1]):
            time.sleep(max(0.0, at - time.monotonic()))
            if p.poll() is None:
                p.send_signal(signal.SIGKILL)
                killed += 1
            p.wait(timeout=60)
        problems = _problems_after_kill(tmp_path, old)
        assert not problems, (rnd, problems)
    assert killed >= 12  # most runs were killed mid-way, not after they had finished
    # the next run of each goes through and cleans what the killed ones left
    procs = {name: subprocess.Popen([sys.executable, "-m", "cli.main", *map(str, args)],
                                    cwd=ROOT, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.PIPE, text=True)
             for name, args in _writers(tmp_path, board_images, last=True).items()}
    for name, p in procs.items():
        _, err = p.communicate(timeout=120)
        # track's run ends at its --max-time (6: gave up, as asked), the others succeed
        assert p.returncode == (6 if name.startswith("track") else 0), (name, err)
    assert not _problems_after_kill(tmp_path, b"")
    for name in ("cam.yaml", "arm.yaml", "simt.yaml", "graph.svg", "tags.png", "board.pdf",
                 "run.mcap", "pick.jsonl"):
        assert (tmp_path / name).read_bytes() != old, name  # each was written anew
    assert _temporaries(tmp_path) == []
    assert list((tmp_path / "pick-frames").glob("*.png"))
    assert list((tmp_path / "track-frames").glob("*.png"))


def test_the_kill_checker_finds_every_kind_of_truncated_file(tmp_path):
    """The check above can fail: a half-written file of each kind is found."""
    (tmp_path / "pick-frames").mkdir()
    halves = {"cam.yaml": b"armsm_version: 1\nimage_width: 640\nimage_hei",
              "arm.yaml": b"armsm_version: 1\nmethod: projective\n",
              "simt.yaml": b"",
              "graph.svg": b"<?xml version='1.0'?>\n<svg><g>",
              "tags.png": b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR",
              "board.pdf": b"%PDF-1.4\n1 0 obj",
              "run.mcap": MCAP_MAGIC + b"\x01\x00\x00",
              "pick.jsonl": b'{"time": 0.0}\n{"time": 0.1, "ki',
              "pick-frames/00000.png": b"\x89PNG\r\n\x1a\n"}
    for name, data in halves.items():
        (tmp_path / name).write_bytes(data)
    found = _problems_after_kill(tmp_path, b"old\n")
    for name in halves:
        assert any(f.startswith(name) for f in found), (name, found)
    assert _problems_after_kill(tmp_path, b"old\n") == found
    for name in halves:
        (tmp_path / name).write_bytes(b"old\n")
    assert _problems_after_kill(tmp_path, b"old\n") == ["pick-frames/00000.png: a truncated PNG"]
