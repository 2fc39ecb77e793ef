"""The cost of typed journal events: writing (``JournalRecorder.emit``), parsing (``events.parse``).

Prints, per event, the median wall time over ``--rounds`` rounds of:
- writing a ``node_finished`` line the old way (a dict, ``json.dumps``, write, flush) and through
  ``Recorder.event`` / ``emit`` (the typed event: built, stamped, rounded, written, flushed, published to
  the data files' subscribers);
- parsing every line of a magnetite run's journal with ``events.parse``, and ``read_journal`` per line.

    python benchmarks/journal_events.py [--n 5000] [--rounds 5]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from bt_lab.clock import SimulatedClock
from bt_lab.run import events as ev
from bt_lab.run.journal import JournalRecorder, read_journal


def _per_event(fn, n: int, rounds: int) -> float:
    times = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        fn(n)
        times.append((time.perf_counter() - t0) / n)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=5000)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    fields = {"node_id": "root/10/repeat/0/do/2#r12", "path": "root/10/repeat/0/do/2", "node": "wait",
              "name": "mixing", "status": "SUCCESS"}
    with tempfile.TemporaryDirectory() as tmp:
        clock = SimulatedClock()
        plain = open(Path(tmp) / "plain.jsonl", "a", encoding="utf-8")

        def old(n):
            for _ in range(n):
                line = {"time": round(float(clock.now()), 6), "event": "node_finished", **fields}
                plain.write(json.dumps(line, default=str) + "\n")
                plain.flush()

        recorder = JournalRecorder(Path(tmp) / "run", clock)

        def shim(n):
            for _ in range(n):
                recorder.event("node_finished", **fields)

        def typed(n):
            for _ in range(n):
                recorder.emit(ev.NodeFinished(**fields))

        results = {"write, old dict": _per_event(old, args.n, args.rounds),
                   "write, Recorder.event (shim)": _per_event(shim, args.n, args.rounds),
                   "write, emit(events.NodeFinished)": _per_event(typed, args.n, args.rounds)}
        recorder.close()
        plain.close()
        from bt_lab.cli import main as bt_lab

        folder = Path(tmp) / "magnetite"
        bt_lab(["run", str(Path(__file__).resolve().parents[1] / "trees" / "magnetite.yaml"), "--out", str(folder),
                "--quiet"])
        lines = read_journal(folder)
        results[f"parse, events.parse ({len(lines)} lines)"] = _per_event(
            lambda n: [ev.parse(line) for line in lines], len(lines), args.rounds)
        results["read_journal (validates with parse)"] = _per_event(
            lambda n: read_journal(folder), len(lines), args.rounds)
    for name, seconds in results.items():
        print(f"{name:45s} {seconds * 1e6:8.1f} us/event")


if __name__ == "__main__":
    main()
