"""A light bus process for the topology tests (``tests/test_bus_zenoh.py``): it opens the bus
as ROLE, publishes a heartbeat on ``state`` every 0.1 s, and every 0.3 s prints one JSON line
with its wall-clock time and the senders whose heartbeat it heard in the last second, until
SECONDS have passed.

    python tests/busnode.py URI ROLE SECONDS
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from armsm.bus import Message, open_bus  # noqa: E402


def main(uri: str, role: str, seconds: float) -> None:
    heard: dict[str, float] = {}
    with open_bus(uri, role=role) as b:
        b.subscribe("state")
        b.announce()
        end, beat, told = time.monotonic() + seconds, 0.0, 0.0
        while time.monotonic() < end:
            now = time.monotonic()
            if now - beat >= 0.1:
                beat = now
                b.publish("state", {"state": "beat"})
            for item in b.poll(0.05):
                if isinstance(item, Message):
                    heard[item.sender] = time.monotonic()
            if now - told >= 0.3:
                told = now
                recent = sorted(s for s, t in heard.items() if now - t <= 1.0)
                print(json.dumps({"t": time.time(), "sender": b.sender, "heard": recent}),
                      flush=True)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], float(sys.argv[3]))
