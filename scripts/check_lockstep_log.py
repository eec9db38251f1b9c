"""Check that a lockstep run's log holds every tick: ``python scripts/check_lockstep_log.py DIR``.

DIR is an ``ehs up --mode sim`` output folder. Reads ``DIR/run.mcap`` with rosbags (an
independent reader, not ours) and counts the distinct tick stamps on ``/ehs/angle``,
``/ehs/pump_voltage`` and ``/ehs/controller/state`` against ``metrics.json["ros"]["plant"]
["ticks"]``. Exit 0 when all three hold every tick, 1 otherwise (the counts are printed).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from rosbags.highlevel import AnyReader

TOPICS = ("/ehs/angle", "/ehs/pump_voltage", "/ehs/controller/state")


def tick_counts(out: Path) -> tuple[int, dict[str, int]]:
    """(ticks the plant ran, distinct ticks per topic in the log)."""
    metrics = json.loads((out / "metrics.json").read_text())
    ticks = int(metrics["ros"]["plant"]["ticks"])
    seen: dict[str, set[int]] = {t: set() for t in TOPICS}  # distinct stamps [ns]
    with AnyReader([out / "run.mcap"]) as reader:
        conns = [c for c in reader.connections if c.topic in TOPICS]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/ehs/controller/state":
                ns = round(msg.data[0] * 1e9)  # the tick time [s] (CONTROLLER_STATE_FIELDS)
            else:
                ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            seen[conn.topic].add(ns)
    return ticks, {t: len(s) for t, s in seen.items()}


def main(argv: list[str]) -> int:
    if len(argv) != 2 or argv[1] in ("-h", "--help"):
        print(__doc__)
        return 2
    ticks, counts = tick_counts(Path(argv[1]))
    complete = all(n == ticks for n in counts.values())
    print(f"{'complete' if complete else 'INCOMPLETE'}: {ticks} ticks; {counts}")
    return 0 if complete else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv))
