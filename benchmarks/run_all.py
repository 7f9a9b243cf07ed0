"""Run every benchmark in benchmarks/ and write what they print to one file.

    python benchmarks/run_all.py [--quick] [--only NAME,...] [--skip NAME,...]
                                 [--out benchmarks/results.md] [--timeout 3600] [--list]

Each ``benchmarks/bench_*.py`` runs as its own process (one after another, so they do not load
the machine for each other), with the round counts of ``QUICK`` under ``--quick`` (a smoke run:
minutes, not the figures to quote). The file starts with the date, the machine (CPU model,
cores, memory, load average before the first benchmark), Python and the source's commit; then
one section per benchmark: its command line, wall time and exit status, and its output as
printed. A benchmark that fails or runs past ``--timeout`` seconds is recorded as such and the
others still run; the exit status is 1 when any failed, else 0. The README's figures are copied
from this file (each benchmark prints ranges across its own interleaved runs).
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hal.atomic import write_text_atomic  # noqa: E402

HERE = Path(__file__).resolve().parent

#: smaller round counts for ``--quick`` (benchmarks not listed run as they are)
QUICK: dict[str, list[str]] = {
    "bench_armcal": ["--seeds", "1", "--tables", "4"],
    "bench_bus": ["--runs", "1", "--cycles", "20", "--listeners", "2", "--cameras", "2",
                  "--seconds", "1", "--flood-seconds", "1"],
    "bench_calibration": ["--scenes", "1"],
    "bench_dobot_protocol": ["--seconds", "0.5"],
    "bench_dofbot_ik": ["--n", "500", "--repeat", "1"],
    "bench_handeye": ["--seeds", "1", "--synthetic", "5"],
    "bench_locate": ["--runs", "2", "--frames", "30"],
    "bench_machines": ["--scenes", "3", "--runs", "2"],
    "bench_reliability": ["--sample", "2", "--truncations", "2"],
    "bench_simworld": ["--runs", "2"],
    "bench_startup": ["--rounds", "3", "--pick-rounds", "1"],
    "bench_track": ["--runs", "5"],
    "bench_view": ["--rounds", "1"],
    "bench_vision": ["--frames", "20", "--reps", "1"],
    "bench_vision_hd": ["--frames", "6", "--runs", "1", "--tags", "1,20"],
}


def benchmarks() -> list[str]:
    """The benchmark scripts' names (``bench_*.py`` in this folder), sorted."""
    return sorted(p.stem for p in HERE.glob("bench_*.py"))


def _names(value: str, known: list[str]) -> list[str]:
    names = [n.strip().removesuffix(".py") for n in value.split(",") if n.strip()]
    names = [n if n.startswith("bench_") else "bench_" + n for n in names]
    unknown = [n for n in names if n not in known]
    if unknown:
        raise SystemExit(f"run_all.py: no such benchmark: {', '.join(unknown)} "
                         f"(there are: {', '.join(known)})")
    return names


def machine() -> list[str]:
    """Lines describing this machine and source."""
    cpu = platform.processor() or platform.machine()
    mem = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                mem = f", {int(line.split()[1]) / 2 ** 20:.1f} GiB memory"
                break
    except OSError:
        pass
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg()) if hasattr(os, "getloadavg") else "?"
    try:
        commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                                capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain",
                                "--untracked-files=no"], capture_output=True, text=True,
                               timeout=10).stdout.strip()
        commit = (commit or "unknown") + (" with uncommitted changes" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        commit = "unknown"
    return [f"- machine: {cpu}, {os.cpu_count()} logical cores{mem}; {platform.system()} "
            f"{platform.release()}",
            f"- load average (1, 5, 15 min) before the first benchmark: {load}",
            f"- Python {platform.python_version()}; source: {commit}"]


def run_one(name: str, extra: list[str], timeout_s: float) -> tuple[str, float, str]:
    """Run ``name`` with ``extra`` arguments: (status, wall seconds, output)."""
    cmd = [sys.executable, str(HERE / f"{name}.py"), *extra]
    t0 = time.monotonic()
    try:
        p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired as exc:
        out = exc.stdout or ""
        out = out.decode(errors="replace") if isinstance(out, bytes) else out
        return f"timed out after {timeout_s:g} s", time.monotonic() - t0, out
    out = p.stdout
    if p.returncode != 0:
        out += ("\n" if out and not out.endswith("\n") else "") + p.stderr
    status = "ok" if p.returncode == 0 else f"failed (exit status {p.returncode})"
    return status, time.monotonic() - t0, out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small round counts (a smoke run)")
    ap.add_argument("--only", default="", help="comma-separated benchmarks to run")
    ap.add_argument("--skip", default="", help="comma-separated benchmarks not to run")
    ap.add_argument("--out", type=Path, default=HERE / "results.md")
    ap.add_argument("--timeout", type=float, default=3600.0,
                    help="seconds one benchmark may run")
    ap.add_argument("--list", action="store_true", help="list the benchmarks and exit")
    args = ap.parse_args()
    known = benchmarks()
    if args.list:
        for n in known:
            print(n, " ".join(QUICK.get(n, [])))
        return 0
    if not args.timeout > 0:
        raise SystemExit(f"run_all.py: --timeout must be > 0, not {args.timeout}")
    chosen = _names(args.only, known) if args.only else known
    skipped = set(_names(args.skip, known)) if args.skip else set()
    chosen = [n for n in chosen if n not in skipped]
    started = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    head = [f"# Benchmark results ({'quick run: smoke figures only' if args.quick else 'full'})",
            "", f"- date: {started}", *machine(),
            f"- command: python benchmarks/run_all.py {' '.join(sys.argv[1:])}".rstrip(), ""]
    sections, failed = [], []
    for name in chosen:
        extra = QUICK.get(name, []) if args.quick else []
        print(f"run_all.py: {name} {' '.join(extra)}".rstrip(), file=sys.stderr, flush=True)
        status, wall, out = run_one(name, extra, args.timeout)
        if status != "ok":
            failed.append(name)
        print(f"run_all.py: {name}: {status}, {wall:.0f} s", file=sys.stderr, flush=True)
        cmd = " ".join([f"python benchmarks/{name}.py", *extra])
        sections += [f"## {name}", "", f"`{cmd}` — {status}, {wall:.0f} s wall", "",
                     "```", out.rstrip("\n"), "```", ""]
    summary = [f"{len(chosen) - len(failed)} of {len(chosen)} benchmarks ran to the end"
               + (f"; failed: {', '.join(failed)}" if failed else ""), ""]
    write_text_atomic(args.out, "\n".join(head + summary + sections))
    print(f"run_all.py: wrote {args.out}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
