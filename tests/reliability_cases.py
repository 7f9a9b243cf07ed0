"""The bad inputs of the CLI reliability suite (``tests/test_reliability_cli.py``) and of its
figures (``benchmarks/bench_reliability.py``): good base files, then hand-made bad files of
every kind, every field of every file replaced by a bad value, bad numbers for every numeric
option, and outputs that are inputs — each run through the ``armsm`` command line in-process
(click's runner), and judged: a documented non-zero exit code, one error line on stderr and no
traceback, no output written, every input unchanged.

Commands are chosen so that a file that *loads* fails right after with a known cheap error (a
160x120 image against a 640x480 calibration, a camera that does not exist): accepted fuzzed files
are told apart by that error (``Case.accepted_by``) and cost no detection or simulation.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import re
import shutil
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
TABLE_FIX = ROOT / "fixtures" / "recorded" / "table"
ERROR_LINE = re.compile(r"^armsm: (usage error|error): \S")
#: values a field of a file is replaced with
BAD_VALUES: tuple = (math.nan, math.inf, "abc", None, [], {}, -1, 0, True, 10 ** 400, [1, 2])


@dataclass
class Case:
    """One command line; ``must_fail``: a bad input (else a fuzzed one, which may be accepted:
    then it fails with ``accepted_by`` in its error line, or exits 0)."""

    kind: str
    name: str
    args: list[str]
    inputs: list[Path] = field(default_factory=list)
    outputs: list[Path] = field(default_factory=list)
    must_fail: bool = True
    accepted_by: str | None = None


@dataclass
class Outcome:
    case: Case
    code: int
    stderr: str
    exception: str | None  # an exception that escaped click's runner (not SystemExit)
    lost: list[str]  # inputs changed or removed
    written: list[str]  # outputs created or changed

    @property
    def traceback(self) -> bool:
        return self.exception is not None or "Traceback" in self.stderr

    @property
    def accepted(self) -> bool:
        return self.code == 0 or bool(self.case.accepted_by and self.case.accepted_by
                                      in self.stderr)

    def problems(self) -> list[str]:
        """What is wrong with this outcome (empty: a clean refusal, or an accepted fuzz)."""
        from cli.main import DOCUMENTED_EXIT_CODES, EXIT_INTERNAL

        out = []
        if self.traceback:
            out.append(f"traceback ({self.exception})")
        if self.lost:
            out.append(f"inputs changed: {self.lost}")
        if self.written:
            out.append(f"outputs written: {self.written}")
        if self.code == 0:
            if self.case.must_fail:
                out.append("exit 0 for a bad input")
            return out
        if self.code not in DOCUMENTED_EXIT_CODES or self.code == EXIT_INTERNAL:
            out.append(f"exit {self.code}")
        lines = [ln for ln in self.stderr.splitlines() if ln.strip()]
        errors = [ln for ln in lines if ERROR_LINE.match(ln)]
        if len(errors) != 1 or lines[-1] != errors[0]:
            out.append(f"not one error line: {lines[-3:]}")
        if self.case.must_fail and self.accepted and self.case.accepted_by:
            out.append("a bad file was accepted")
        return out


# ---------------------------------------------------------------------------------------------
# base files
# ---------------------------------------------------------------------------------------------
def make_base(d: Path) -> dict[str, Path]:
    """Good files of every kind in ``d``: image, tiny image, camera, table (projective with the
    camera, and seed), layout, scene, pick and track configurations, a recording."""
    import cv2
    import numpy as np

    import hal
    from calib.files import CameraModel, save_camera
    from calib.table import calibrate_table, load_layout, save_table
    from vision.detect import DetectorConfig, TagDetector

    d.mkdir(parents=True, exist_ok=True)
    b = {k: d / v for k, v in dict(
        image="table.jpg", tiny="tiny.png", camera="camera.yaml", table="table.yaml",
        seed="seed.yaml", layout="layout.yaml", scene="scene.yaml", pick="pick.yaml",
        track="track.yaml", rec="rec", missing="no-such-recording").items()}
    shutil.copy(TABLE_FIX / "000000.jpg", b["image"])
    cv2.imwrite(str(b["tiny"]), np.full((120, 160), 128, np.uint8))
    frame = hal.open_camera(f"recorded://{TABLE_FIX}").read()
    c = frame.truth["camera"]
    k = np.array([[c["fx"], 0, c["cx"]], [0, c["fy"], c["cy"]], [0, 0, 1.0]])
    cam = CameraModel(k, np.asarray(c["dist"], float)[:5], c["width"], c["height"])
    save_camera(b["camera"], cam)
    dets = TagDetector(DetectorConfig(quad_decimate=1.0)).detect(frame.image)
    layout = load_layout("seed")
    save_table(b["table"], calibrate_table(dets, layout, frame.size, camera=cam))
    save_table(b["seed"], calibrate_table(dets, layout, frame.size, method="seed"))
    shutil.copy(ROOT / "calib" / "layouts" / "seed.yaml", b["layout"])
    shutil.copy(ROOT / "armsm" / "scenes" / "table.yaml", b["scene"])
    b["pick"].write_text("version: 1\nperceive_frames: 5\nmin_seen: 3\ncluster_mm: 12\n"
                         "pick: {brick_height_mm: 15, approach_mm: 40, travel_mode: jump}\n")
    b["track"].write_text("version: 1\nsettle_s: 0.3\ndistance_mm: [180, 300]\n"
                          "servo: jacobian\nmin_depth_frames: 8\n")
    shutil.copytree(TABLE_FIX, b["rec"])
    return b


# ---------------------------------------------------------------------------------------------
# mutations
# ---------------------------------------------------------------------------------------------
def leaves(doc, path=()) -> Iterator[tuple]:
    """Paths (tuples of keys and indices) of every leaf and every mapping key of ``doc``."""
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield (*path, k)
            if isinstance(v, (dict, list)):
                yield from leaves(v, (*path, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield (*path, i)
            if isinstance(v, (dict, list)):
                yield from leaves(v, (*path, i))


def replaced(doc, path: tuple, value):
    """A copy of ``doc`` with the item at ``path`` replaced (``...``: deleted)."""
    out = copy.deepcopy(doc)
    node = out
    for k in path[:-1]:
        node = node[k]
    if value is ...:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return out


def dump(value) -> str:
    """YAML text (NaN and inf as YAML's .nan/.inf, huge integers as they are)."""
    return yaml.safe_dump(value, sort_keys=False)


# ---------------------------------------------------------------------------------------------
# the cases
# ---------------------------------------------------------------------------------------------
#: how each kind of file is loaded, given its path: (args, the error of an accepted file)
def loaders(b: dict[str, Path]) -> dict[str, tuple]:
    return {
        "table": (lambda f: ["locate", b["tiny"], "--table", f, "--no-bricks"],
                  "image is 160x120"),
        "seed table": (lambda f: ["locate", b["tiny"], "--table", f, "--no-bricks"],
                       "image is 160x120"),
        "camera": (lambda f: ["detect", b["tiny"], "--camera", f, "--tag-size", "30"],
                   "image " + str(b["tiny"])),
        "layout": (lambda f: ["calibrate", "table", b["tiny"], "--layout", f, "-o",
                              b["out"]], "not visible in the image"),
        "scene": (lambda f: ["arm", "--hal", f"sim://{f}", "pose"], None),
        "pick config": (lambda f: ["pick", "--config", f, "--hal", "fake://", "--camera",
                                   f"recorded://{b['missing']}", "--table", b["table"]],
                        "is not a directory"),
        "track config": (lambda f: ["track", "--config", f, "--hal", "fake://?model=dofbot",
                                    "--camera", f"recorded://{b['missing']}"],
                         "is not a directory"),
    }


def file_cases(b: dict[str, Path], d: Path, *, values=BAD_VALUES,
               truncations: int | None = None, sample: int | None = None) -> list[Case]:
    """Every file kind: each field replaced by each of ``values`` and deleted (fuzz), each
    truncation of the file at a line (``truncations``: at most that many, evenly spread), and
    hand-made bad files (must fail); ``sample``: at most that many field replacements per
    kind, evenly spread (deterministic)."""
    d.mkdir(parents=True, exist_ok=True)
    cases: list[Case] = []
    base_of = {"table": b["table"], "seed table": b["seed"], "camera": b["camera"],
               "layout": b["layout"], "scene": b["scene"], "pick config": b["pick"],
               "track config": b["track"]}
    n = 0
    for kind, (args_for, accepted_by) in loaders(b).items():
        text = base_of[kind].read_text()
        doc = yaml.safe_load(text)

        def add(body: str | bytes, name: str, must_fail: bool, kind=kind, args_for=args_for,
                accepted_by=accepted_by) -> None:
            nonlocal n
            n += 1
            f = d / f"{kind.replace(' ', '_')}-{n}.yaml"
            if isinstance(body, bytes):
                f.write_bytes(body)
            else:
                f.write_text(body)
            cases.append(Case(kind, name, [str(a) for a in args_for(f)], inputs=[f],
                              outputs=[b["out"]], must_fail=must_fail,
                              accepted_by=accepted_by))

        edits = [(path, v) for path in leaves(doc) for v in (*values, ...)]
        if sample is not None and len(edits) > sample:
            edits = [edits[int(i * len(edits) / sample)] for i in range(sample)]
        for path, v in edits:
            add(dump(replaced(doc, path, v)), f"{'.'.join(map(str, path))} = "
                f"{'deleted' if v is ... else repr(v)[:20]}", must_fail=False)
        lines = text.splitlines(keepends=True)
        cuts = range(len(lines))
        if truncations is not None and len(lines) > truncations:
            cuts = sorted({int(i * len(lines) / truncations) for i in range(truncations)})
        for cut in cuts:
            add("".join(lines[:cut]) + (lines[cut][:len(lines[cut]) // 2] if cut else ""),
                f"truncated at line {cut}", must_fail=False)
        for body, name in (("", "empty"), ("[1, 2, 3]\n", "a list"), ("{{{\n", "not YAML"),
                           (b"\x00\xff\xfe\x80", "binary"), ("- " * 3 + "x\n", "nested list"),
                           ("a: b\n", "unrelated mapping")):
            add(body, name, must_fail=kind not in ("pick config", "track config")
                or name not in ("empty",))
    cases += specific_file_cases(b, d)
    return cases


def specific_file_cases(b: dict[str, Path], d: Path) -> list[Case]:
    """Hand-made bad files that must be refused, named after what is wrong."""
    d.mkdir(parents=True, exist_ok=True)
    out = []
    table = yaml.safe_load(b["table"].read_text())
    seed = yaml.safe_load(b["seed"].read_text())
    camera = yaml.safe_load(b["camera"].read_text())
    scene = yaml.safe_load(b["scene"].read_text())
    loc = loaders(b)

    def bad(kind, name, body):
        f = d / f"bad-{len(out)}.yaml"
        f.write_text(body if isinstance(body, str) else dump(body))
        args_for, accepted_by = loc[kind]
        out.append(Case(kind, name, [str(a) for a in args_for(f)], inputs=[f],
                        outputs=[b["out"]], accepted_by=accepted_by))

    r = table["camera_pose"]["R_wc"]
    bad("table", "R_wc scaled by 2", replaced(table, ("camera_pose", "R_wc"),
                                              [[2 * v for v in row] for row in r]))
    bad("table", "R_wc a reflection", replaced(table, ("camera_pose", "R_wc"),
                                               [[-v for v in row] for row in r]))
    bad("table", "camera without its pose", replaced(table, ("camera_pose",), ...))
    bad("table", "a residual missing", replaced(table, ("residuals", 0), ...))
    bad("table", "homography of zeros", replaced(table, ("homography",), [[0.0] * 3] * 3))
    bad("seed table", "mm_per_px 0", replaced(seed, ("seed", "mm_per_px"), 0))
    bad("seed table", "dilation [0, 0]", replaced(seed, ("seed", "dilation"), [0, 0]))
    bad("seed table", "dilation [nan, 1]", replaced(seed, ("seed", "dilation"), [math.nan, 1]))
    cut = b["table"].read_text().split("camera_pose:")[0]
    bad("table", "truncated before camera_pose", cut)
    bad("camera", "3 distortion coefficients", replaced(
        camera, ("distortion_coefficients",), {"rows": 1, "cols": 3, "data": [0.1, 0, 0]}))
    bad("camera", "focal length 0", replaced(camera, ("camera_matrix", "data", 0), 0))
    bad("camera", "camera_matrix last row", replaced(camera, ("camera_matrix", "data", 8), 0))
    bad("scene", "no camera", replaced(scene, ("camera",), ...))
    bad("scene", "fps 0", replaced(scene, ("fps",), 0))
    bad("scene", "fps nan", replaced(scene, ("fps",), math.nan))
    bad("scene", "tag x_mm a string", replaced(scene, ("tags", 0, "x_mm"), "abc"))
    bad("scene", "camera fx negative", replaced(scene, ("camera", "fx"), -600))
    bad("pick config", "perceive_frames a string", "version: 1\nperceive_frames: abc\n")
    bad("pick config", "perceive_frames 0", "version: 1\nperceive_frames: 0\n")
    bad("pick config", "drop_tags a list", "version: 1\npick: {drop_tags: [1, 2]}\n")
    bad("pick config", "cluster_mm nan", "version: 1\ncluster_mm: .nan\n")
    bad("pick config", "home_when_done a number", "version: 1\nhome_when_done: 3\n")
    bad("track config", "settle_s a string", "version: 1\nsettle_s: abc\n")
    bad("track config", "distance_mm one number", "version: 1\ndistance_mm: 180\n")
    bad("track config", "servo a number", "version: 1\nservo: 3\n")
    return out


def recording_cases(b: dict[str, Path], d: Path) -> list[Case]:
    """Broken recordings (``meta.json``, ``frames.jsonl``, frames) and ones too short for the
    tracks: ``locate recorded://DIR`` must refuse each."""
    d.mkdir(parents=True, exist_ok=True)
    out = []
    meta = json.loads((b["rec"] / "meta.json").read_text())
    entries = [json.loads(ln) for ln in (b["rec"] / "frames.jsonl").read_text().splitlines()]

    def rec(name, meta_doc=meta, lines=None, drop=()):
        r = d / f"rec-{len(out)}"
        shutil.copytree(b["rec"], r)
        (r / "meta.json").write_text(meta_doc if isinstance(meta_doc, str)
                                     else json.dumps(meta_doc))
        if lines is not None:
            (r / "frames.jsonl").write_text("".join(ln + "\n" for ln in lines))
        for f in drop:
            (r / f).unlink()
        out.append(Case("recording", name, ["locate", f"recorded://{r}", "--table",
                                            str(b["table"]), "--no-bricks"], inputs=[r]))

    rec("meta.json a list", "[1, 2]")
    rec("meta.json a number", "3")
    rec("meta.json not JSON", "{nope")
    rec("meta.json of another format", {**meta, "format": "mp4"})
    rec("meta.json of version 9", {**meta, "version": 9})
    rec("frames.jsonl with a list line", lines=["[1, 2]"])
    rec("frames.jsonl with a number line", lines=["7"])
    rec("frames.jsonl garbage", lines=["{nope"])
    rec("frame time a string", lines=[json.dumps({**e, "t": "soon"}) for e in entries])
    rec("frame time NaN", lines=[json.dumps({**e, "t": math.nan}) for e in entries])
    rec("fewer frames than meta.json says", lines=[json.dumps(e) for e in entries[:2]])
    one = {**meta, "frames": 1}
    rec("1 frame: too few for the tracks", one, lines=[json.dumps(entries[0])])
    rec("2 frames: too few for the tracks", {**meta, "frames": 2},
        lines=[json.dumps(e) for e in entries[:2]])
    rec("a frame file missing", drop=[entries[1]["color"]])
    rec("no frames at all", {**meta, "frames": 0}, lines=[])
    return out


#: numeric options: (args before, option, args after, the option's bad values beyond the
#: common ones)
NUMERIC = [
    (["calibrate", "table", "IMAGE", "--layout", "seed", "-o", "OUT"], "--max-residual", [],
     ["-1"]),
    (["calibrate", "table", "IMAGE", "--layout", "seed", "-o", "OUT"], "--decimate", [], ["0.5"]),
    (["calibrate", "camera", "IMAGE", "--board", "9x6", "-o", "OUT"], "--square", [], ["0", "-3"]),
    (["calibrate", "camera", "IMAGE", "--board", "9x6", "--square", "25", "-o", "OUT"],
     "--max-rms", [], ["-1"]),
    (["locate", "IMAGE", "--table", "TABLE"], "--height", [], []),
    (["locate", "IMAGE", "--table", "TABLE"], "--tag-height", [], []),
    (["locate", "IMAGE", "--table", "TABLE"], "--decimate", [], ["0"]),
    (["locate", "IMAGE", "--table", "TABLE"], "--frames", [], ["0", "-1", "1.5"]),
    (["detect", "IMAGE"], "--decimate", [], ["0"]),
    (["detect", "IMAGE"], "--sigma", [], ["-1"]),
    (["detect", "IMAGE"], "--sharpening", [], ["-1"]),
    (["detect", "IMAGE"], "--min-white-black-diff", [], ["-1", "256", "1.5"]),
    (["detect", "IMAGE", "--camera", "CAMERA"], "--tag-size", [], ["0", "-30"]),
    (["pick"], "--fps", [], ["0", "1e6"]),
    (["pick"], "--max-time", [], ["0", "-1"]),
    (["pick"], "--speed", [], ["0"]),
    (["track"], "--fps", [], ["0"]),
    (["track"], "--max-time", [], ["0"]),
    (["camera", "--camera", "fake"], "--fps", [], ["0"]),
    (["camera", "--camera", "fake"], "--max-time", [], ["-1"]),
    (["arm", "--hal", "fake://"], "--timeout", ["move", "200", "0", "50"], ["0", "-1"]),
    (["arm", "--hal", "fake://", "move"], "", ["0", "50"], []),
    (["arm", "--hal", "fake://", "joints", "0", "40"], "", ["30", "0"], []),
    (["arm", "--hal", "fake://?model=dofbot", "buzzer"], "", [], ["-1", "1e308"]),
    (["sim", "dobot"], "--udp", ["--seconds", "0.01"], ["0", "70000", "-1", "1.5"]),
    (["sim", "dobot"], "--tcp", ["--seconds", "0.01"], ["0", "65536"]),
    (["sim", "dobot", "--pty"], "--loss", [], ["1", "-0.1"]),
    (["sim", "dobot", "--pty"], "--time-scale", [], ["0"]),
    (["sim", "dobot", "--pty"], "--seconds", [], ["-1"]),
    (["bus", "echo", "--bus", "inproc://x"], "--timeout", [], ["-1"]),
    (["bus", "semaphore", "green", "--bus", "inproc://x"], "--wait", [], ["-1"]),
    (["carrier", "--bus", "inproc://x"], "--max-time", [], ["0"]),
    (["carrier", "--bus", "inproc://x"], "--wait-arm", [], ["-1"]),
    (["track"], "--block", ["255"], []),
    (["calibrate", "arm", "--hal", "fake://", "--camera", "fake", "--intrinsics", "CAMERA",
      "-o", "OUT"], "--tag-size", [], ["0"]),
    (["calibrate", "arm", "--hal", "fake://", "--camera", "fake", "--intrinsics", "CAMERA",
      "-o", "OUT"], "--settle", [], ["-1"]),
]
COMMON_BAD_NUMBERS = ["nan", "inf", "-inf", "1e309", "NaN", "abc", ""]


def numeric_cases(b: dict[str, Path]) -> list[Case]:
    subst = {"IMAGE": str(b["image"]), "OUT": str(b["out"]), "TABLE": str(b["table"]),
             "CAMERA": str(b["camera"])}
    out = []
    for before, opt, after, extra in NUMERIC:
        for v in COMMON_BAD_NUMBERS + extra:
            if v == "" and not opt:
                continue  # an empty positional is not a number given
            args = [subst.get(a, a) for a in before] + ([opt] if opt else []) + [v] + after
            out.append(Case("number", f"{' '.join(before[:2])} {opt or 'arg'} {v!r}", args,
                            inputs=[b["image"], b["table"], b["camera"]],
                            outputs=[b["out"]]))
    return out


def same_file_cases(b: dict[str, Path]) -> list[Case]:
    """Outputs that are inputs: each must be refused with the input unchanged."""
    img, cam, tab, lay = (str(b[k]) for k in ("image", "camera", "table", "layout"))
    rows = [
        (["calibrate", "table", img, "--layout", lay, "--camera", cam, "-o", cam], cam),
        (["calibrate", "table", img, "--layout", lay, "-o", lay], lay),
        (["calibrate", "table", img, "--layout", "seed", "-o", img], img),
        (["calibrate", "camera", img, "--board", "9x6", "--square", "25", "-o", img], img),
        (["pick", "--hal", "fake://", "--camera", f"recorded://{b['rec']}", "--table", tab,
          "--log", tab], tab),
        (["pick", "--config", str(b["pick"]), "--log", str(b["pick"])], b["pick"]),
        (["pick", "--scene", str(b["scene"]), "--log", str(b["scene"])], b["scene"]),
        (["track", "--config", str(b["track"]), "--log", str(b["track"])], b["track"]),
        (["calibrate", "arm", "--hal", "fake://", "--camera", "fake", "--intrinsics", cam,
          "-o", cam], cam),
        (["record", "--camera", f"recorded://{b['rec']}", "--out", str(b["rec"])], b["rec"]),
        (["calibrate", "table", img, "--layout", lay, "-o", str(b["table"]).replace(
            "table.yaml", "./table.yaml"), "--camera", tab], tab),
    ]
    return [Case("output is input", " ".join(a[:2]) + f" {Path(str(src)).name}",
                 [str(x) for x in a], inputs=[Path(src)]) for a, src in rows]


def all_cases(b: dict[str, Path], d: Path, *, values=BAD_VALUES,
              truncations: int | None = None, sample: int | None = None) -> list[Case]:
    """Every case (``file_cases``' options), in a fresh folder ``d``."""
    b = {**b, "out": d / "out.yaml"}
    return (file_cases(b, d / "files", values=values, truncations=truncations, sample=sample)
            + recording_cases(b, d / "recordings") + numeric_cases(b) + same_file_cases(b))


# ---------------------------------------------------------------------------------------------
# running one
# ---------------------------------------------------------------------------------------------
def _snapshot(p: Path):
    if p.is_dir():
        return {str(f.relative_to(p)): hashlib.sha1(f.read_bytes()).hexdigest()
                for f in sorted(p.rglob("*")) if f.is_file()}
    if p.is_file():
        return hashlib.sha1(p.read_bytes()).hexdigest()
    return None


def run_case(case: Case) -> Outcome:
    """Run one case in-process and judge what it did."""
    from click.testing import CliRunner

    from cli.main import cli
    from hal.simworld import forget_worlds

    before_in = [_snapshot(p) for p in case.inputs]
    before_out = [_snapshot(p) for p in case.outputs]
    r = CliRunner().invoke(cli, case.args)
    forget_worlds()
    exc = r.exception if r.exception is not None and not isinstance(r.exception,
                                                                     SystemExit) else None
    lost = [str(p) for p, s in zip(case.inputs, before_in) if _snapshot(p) != s]
    written = [str(p) for p, s in zip(case.outputs, before_out) if _snapshot(p) != s]
    return Outcome(case, r.exit_code, r.stderr, None if exc is None else repr(exc)[:200],
                   lost, written)


def tally(outcomes: list[Outcome]) -> dict[str, int]:
    """The figures: cases, clean refusals, accepted (fuzzed, valid), tracebacks, files lost
    (inputs changed or outputs written), other problems."""
    return {
        "cases": len(outcomes),
        "must fail": sum(o.case.must_fail for o in outcomes),
        "clean errors": sum(not o.problems() and not o.accepted for o in outcomes),
        "accepted (valid fuzz)": sum(not o.problems() and o.accepted for o in outcomes),
        "tracebacks": sum(o.traceback for o in outcomes),
        "internal errors (exit 70)": sum(o.code == 70 for o in outcomes),
        "files lost": sum(bool(o.lost or o.written) for o in outcomes),
        "other problems": sum(bool(o.problems()) and not o.traceback
                              and not (o.lost or o.written) for o in outcomes),
    }
