"""Per-tick cost of the bt-lab runner over bare py_trees on the same ~500-node tree.

The tree: ``repeat`` (``times: ROUNDS``) over a sequence of 10 sequences of 49 ``elapsed: 0 s`` conditions
(about 500 nodes), so every tick runs one round and every node of the body finishes in it (the worst case
for the journal: one ``node_finished`` line per node per tick). Three ways to tick the same built tree:

- bare:      ``root.tick_once()`` in a loop (py_trees alone);
- runner:    ``Runner.tick()`` + ``Runner.next_deadline()`` (the one walk per tick for deadlines/progress);
- journaled: the same, with every node journaling its outcome to a ``journal.jsonl`` (``tree.replay``'s
             ``NodeJournal`` visitor, ``run.journal.JournalRecorder``), written once per tick.

Prints the mean time per tick of each (the process's CPU time, user and system, so that other processes on
a shared machine count less; the best of ``REPEATS`` interleaved runs) and the ratios to bare.
Run: ``python benchmarks/tick_overhead.py``.
"""

from __future__ import annotations

import sys
import tempfile
import time

from bt_lab.clock import SimulatedClock
from bt_lab.run.journal import JournalRecorder
from bt_lab.run.runner import Runner
from bt_lab.testing import make_context, mock_bench
from bt_lab.tree.builder import build_tree
from bt_lab.tree.loader import loads_protocol
from bt_lab.tree.replay import instrument

ROUNDS = 200
REPEATS = 7
GROUPS, LEAVES = 10, 49


def protocol_text(rounds: int = ROUNDS) -> str:
    lines = ["protocol: tick overhead", "tree:", "  repeat:", f"    times: {rounds}", "    do:", "      sequence:"]
    for _ in range(GROUPS):
        lines.append("        - sequence:")
        lines += ["            - elapsed: 0 s"] * LEAVES
    return "\n".join(lines) + "\n"


def build(journal_folder=None):
    clock = SimulatedClock()
    bench = mock_bench(clock=clock)
    recorder = JournalRecorder(journal_folder, clock) if journal_folder else None
    ctx = make_context(bench, recorder=recorder)
    root = build_tree(loads_protocol(protocol_text(), lab=bench.lab).root, ctx)
    visitors = [instrument(root, ctx)] if recorder is not None else []
    return root, clock, recorder, visitors, sum(1 for _ in root.iterate())


def per_tick(kind: str) -> tuple[float, int]:
    with tempfile.TemporaryDirectory() as folder:
        root, clock, recorder, visitors, n = build(folder if kind == "journaled" else None)
        runner = Runner(root, clock, flush=recorder.flush if recorder is not None else None, visitors=visitors)
        ticks = 0
        t0 = time.process_time()
        while ticks < ROUNDS:
            if kind == "bare":
                root.tick_once()
            else:
                runner.tick()
                runner.next_deadline()
            ticks += 1
        dt = (time.process_time() - t0) / ticks
        if recorder is not None:
            recorder.flush()
        return dt, n


def main() -> int:
    best: dict[str, float] = {}
    nodes = 0
    for _ in range(REPEATS):  # the best of several, interleaved: a shared machine
        for kind in ("bare", "runner", "journaled"):
            dt, nodes = per_tick(kind)
            best[kind] = min(best.get(kind, dt), dt)
    print(f"tree: {nodes} nodes, {ROUNDS} ticks, every node finishing every tick")
    for kind in ("bare", "runner", "journaled"):
        print(f"{kind:10s} {best[kind] * 1e3:8.3f} ms/tick   {best[kind] / best['bare']:5.2f}x bare")
    return 0


if __name__ == "__main__":
    sys.exit(main())
