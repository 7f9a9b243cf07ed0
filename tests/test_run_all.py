"""benchmarks/run_all.py: runs the benchmarks it is given and writes what they print to one
file, with the date and the machine; a bad name is refused before anything runs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RUN_ALL = ROOT / "benchmarks" / "run_all.py"


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(RUN_ALL), *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)


def test_lists_every_benchmark():
    p = _run("--list")
    assert p.returncode == 0
    listed = [line.split()[0] for line in p.stdout.splitlines()]
    assert listed == sorted(f.stem for f in (ROOT / "benchmarks").glob("bench_*.py"))


def test_writes_the_figures_of_what_it_ran(tmp_path):
    out = tmp_path / "results.md"
    p = _run("--quick", "--only", "dofbot_ik", "--out", str(out))
    assert p.returncode == 0, p.stderr
    text = out.read_text()
    assert text.startswith("# Benchmark results (quick run")
    assert "- date: " in text and "- machine: " in text and "logical cores" in text
    assert "1 of 1 benchmarks ran to the end" in text
    assert "## bench_dofbot_ik" in text and "--n 500 --repeat 1` — ok" in text
    section = text.split("## bench_dofbot_ik", 1)[1]
    assert section.count("```") == 2 and len(section.split("```")[1].strip()) > 0
    assert "## bench_machines" not in text


def test_an_unknown_benchmark_is_refused_and_nothing_written(tmp_path):
    out = tmp_path / "results.md"
    p = _run("--only", "dofbot_ik,no_such_thing", "--out", str(out))
    assert p.returncode != 0
    assert "no such benchmark: bench_no_such_thing" in p.stderr
    assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert not out.exists()
