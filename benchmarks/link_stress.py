"""The exchange area under stress (a benchmark: prints, never asserts).

    .venv/bin/python benchmarks/link_stress.py [--cycles 100000] [--cycle-ms 1]
        [--json OUT]

A writer process publishes updates back to back, every field of each following from
its update number (inference/link_selftest.py's pattern); a reader in this process reads
the area on a fixed cycle of ``--cycle-ms`` for ``--cycles`` cycles, checks every copy
it gets, and reports the torn copies (must be 0), the cycles the writer was busy on
every try, the updates seen, and the cycle's jitter (how late each cycle started:
p50, p99, max), with the same read done without the seqlock's checks beside it, to
show that the check is what keeps the copies whole.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import time
from pathlib import Path

import numpy as np

from inference import robot_link as rl
from inference.link_selftest import follows_pattern, publish_back_to_back
from inference.robot_link import LinkReader


def unchecked_read(reader: LinkReader) -> rl.Snapshot | None:
    """The same copy without the seqlock's two checks (for contrast only)."""
    buf = reader._buf
    body = bytes(buf[rl._BODY_AT : rl._BODY_AT + rl._BODY.size])
    heartbeat, heartbeat_s, update, timestamp_s, count, belt_mm = rl._BODY.unpack(body)
    if count > reader.slot_count:
        return None
    raw = bytes(buf[rl.HEADER_SIZE : rl.HEADER_SIZE + count * rl.SLOT_SIZE])
    slots = rl._unpack_slots(raw, count)
    return rl.Snapshot(0, heartbeat, heartbeat_s, update, timestamp_s, slots, belt_mm)


def run(cycles: int, cycle_s: float, checked: bool) -> dict:
    name = f"mixline-stress-{os.getpid()}-{checked}"
    ctx = mp.get_context("fork")
    ready, stop = ctx.Event(), ctx.Event()
    proc = ctx.Process(target=publish_back_to_back, args=(name, ready, stop), daemon=True)
    proc.start()
    ready.wait(10)
    torn = busy = 0
    seen = set()
    late = np.zeros(cycles)
    with LinkReader(name) as reader:
        deadline = time.monotonic()
        for i in range(cycles):
            now = time.monotonic()
            if deadline > now:
                time.sleep(deadline - now)
                now = time.monotonic()
            late[i] = now - deadline
            snap = reader.read() if checked else unchecked_read(reader)
            if snap is None:
                busy += 1
            else:
                torn += not follows_pattern(snap)
                seen.add(snap.update)
            deadline += cycle_s
            if now - deadline > cycle_s:  # fell a whole cycle behind: skip ahead
                deadline = now
    stop.set()
    proc.join(10)
    ms = late * 1000
    return {
        "seqlock": checked,
        "cycles": cycles,
        "torn": torn,
        "busy": busy,
        "updates_seen": len(seen),
        "jitter_ms": {
            "p50": round(float(np.percentile(ms, 50)), 3),
            "p99": round(float(np.percentile(ms, 99)), 3),
            "max": round(float(ms.max()), 3),
        },
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cycles", type=int, default=100_000)
    parser.add_argument("--cycle-ms", type=float, default=1.0)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    out = {
        "checked": run(args.cycles, args.cycle_ms / 1000, True),
        "unchecked": run(min(args.cycles, 20_000), args.cycle_ms / 1000, False),
    }
    print(json.dumps(out, indent=1))
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
