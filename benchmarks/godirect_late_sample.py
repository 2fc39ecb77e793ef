"""How hard the runner works while a Go Direct probe's sample is late.

A probe that never answers (connected and streaming, no sample: the stand-in ``godirect`` of
tests/test_godirect.py) is read by one leaf under the runner on the wall clock until its timeout.
Prints the ticks and the CPU time the runner used. ``--before`` puts back the ``next_deadline`` of
before the fix (the due time, which stays in the past once the period has gone), for comparison.

    python benchmarks/godirect_late_sample.py [--timeout 2] [--before]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import py_trees
from py_trees.common import Status

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_godirect import PH, stand_in_godirect  # noqa: E402 - the stand-in lives with the tests

from bt_lab.clock import WallClock  # noqa: E402
from bt_lab.drivers.probes.base import ProbeError  # noqa: E402
from bt_lab.drivers.probes.godirect import GoDirectPhProbe, GoDirectProbe  # noqa: E402
from bt_lab.run.runner import Runner  # noqa: E402


class Measure(py_trees.behaviour.Behaviour):
    """request() in initialise, poll() in update, as the measure leaf does."""

    def __init__(self, probe):
        super().__init__("measure")
        self.probe = probe

    def initialise(self):
        self.probe.request()

    def update(self):
        try:
            return Status.RUNNING if self.probe.poll() is None else Status.SUCCESS
        except ProbeError:
            return Status.FAILURE

    def terminate(self, new_status):
        if new_status == Status.INVALID:
            self.probe.cancel()

    def next_deadline(self):
        return self.probe.next_deadline()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timeout", type=float, default=2.0, help="the probe's timeout_s (wall seconds)")
    ap.add_argument("--before", action="store_true", help="next_deadline as it was before the fix")
    args = ap.parse_args()
    sys.modules["godirect"] = stand_in_godirect([dict(PH, silent=True)])
    if args.before:
        GoDirectProbe.next_deadline = lambda self: (None if self._requested_at is None
                                                    else self._requested_at + self.period_s)
    clock = WallClock()
    with GoDirectPhProbe(period_s=0.2, timeout_s=args.timeout, clock=clock, name="ph") as probe:
        probe.open()
        runner = Runner(Measure(probe), clock)
        cpu = time.process_time()
        outcome = runner.run()
        cpu = time.process_time() - cpu
    print(f"next_deadline {'before' if args.before else 'now'}: {outcome.status} after "
          f"{outcome.ended - outcome.started:.2f} s wall, {runner.ticks} ticks, {cpu:.2f} s CPU (process)")


if __name__ == "__main__":
    main()
