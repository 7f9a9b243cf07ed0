"""Dobot protocol figures: encode + decode cost per frame, and round trips per second against
the device simulator over loopback UDP and a pty.

    python benchmarks/bench_dobot_protocol.py [--seconds 2]

Prints measured figures only; the README quotes a run.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import hal  # noqa: E402
from hal.dobot import protocol as p  # noqa: E402
from hal.dobot.simulator import DobotDevice, PtyServer, UdpServer  # noqa: E402


def codec(n: int = 20000) -> dict[str, float]:
    frames = [
        p.request("SetPTPCmd", 1, 250.0, 10.0, -20.0, 5.0),
        p.request("GetPose"),
        p.reply(p.COMMANDS["GetPose"], False, 200.0, 0.0, 50.0, 0.0, 0.0, 8.2, 34.6, 0.0),
    ]
    out = {}
    for f in frames:
        reps = []
        for _ in range(5):
            t0 = time.perf_counter()
            for _ in range(n):
                p.decode_frame(p.encode_frame(f.id, f.ctrl, f.params))
            reps.append((time.perf_counter() - t0) / n * 1e6)
        out[f"encode+decode id {f.id} ({len(f.params)} B params)"] = statistics.median(reps)
    dec = p.StreamDecoder()
    stream = b"".join(f.encode() for f in frames) * 1000
    t0 = time.perf_counter()
    got = sum(len(dec.feed(stream[i:i + 64])) for i in range(0, len(stream), 64))
    out["stream decoder, 64-byte chunks (per frame)"] = (time.perf_counter() - t0) / got * 1e6
    return out


def round_trips(kind: str, seconds: float) -> tuple[float, float]:
    dev = DobotDevice()
    srv = (UdpServer(dev) if kind == "udp" else PtyServer(dev)).start()
    uri = (f"dobot+udp://127.0.0.1:{srv.address[1]}" if kind == "udp"
           else f"dobot+serial://{srv.port}")
    arm = hal.open_arm(uri)
    try:
        lat = []
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            t0 = time.perf_counter()
            arm.pose()
            lat.append(time.perf_counter() - t0)
    finally:
        arm.close()
        srv.close()
    return len(lat) / sum(lat), statistics.median(lat) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=2.0)
    args = ap.parse_args()
    print("codec (median of 5 runs, µs per frame):")
    for name, us in codec().items():
        print(f"  {name:48s} {us:7.2f} µs")
    print("round trips against the simulator (GetPose request + reply):")
    for kind in ("udp", "serial"):
        rate, med = round_trips(kind, args.seconds)
        print(f"  {kind:6s} {rate:8.0f} round trips/s   median {med:.3f} ms")


if __name__ == "__main__":
    main()
