"""The testing kit as a user meets it: the example of docs/testing.md, run as a test."""

from py_trees.common import Status

from bt_lab.testing import tick_until
from bt_lab.tree.leaves import BenchLeaf


# --8<-- [start:custom-leaf]
class PurgeLine(BenchLeaf):
    """A user's leaf: flush a dispenser's line with `ml` mL into the waste, then switch the heater off."""

    kind = "dispense"

    def __init__(self, spec, ctx, reagent, ml):
        super().__init__(spec, ctx)
        self.reagent, self.ml = reagent, ml

    def start(self):  # initialise(): start the work, never wait for it
        self.start_action(reagent=self.reagent, volume_ml=self.ml)
        self.bench.dispensers[self.reagent].start(self.ml)

    def poll(self):  # update(): poll it and return at once
        if not self.bench.dispensers[self.reagent].poll():
            return Status.RUNNING
        self.bench.relays["heater"].set(False)
        self.finish_action(reagent=self.reagent, volume_ml=self.ml)
        return Status.SUCCESS

    def cancel(self):  # terminate(INVALID): leave the device safe
        self.bench.dispensers[self.reagent].cancel()

    def next_deadline(self):  # when the runner should tick next; a simulated clock jumps there
        return self.bench.dispensers[self.reagent].next_deadline()


def test_purge_line(run_context, sim_clock):
    from types import SimpleNamespace

    spec = SimpleNamespace(name="purge NaOH", path="root", type="purge")
    leaf = PurgeLine(spec, run_context, "NaOH", 2.0)
    assert tick_until(leaf, sim_clock) == Status.SUCCESS
    bench = run_context.bench
    assert bench.dispensers["NaOH"].called("start") == [("start", 2.0)]
    assert bench.relays["heater"].called("set") == [("set", False)]
    assert sim_clock.now() == 2.0  # the mock dispenser flows 1 mL/s; the clock jumped straight there
    kinds = [e["event"] for e in run_context.recorder.events]
    assert kinds == ["action_started", "action_finished"]
# --8<-- [end:custom-leaf]


def test_mock_bench_has_a_mock_for_every_device_of_the_lab(bench, lab):
    assert set(bench.dispensers) == set(lab.dispensers)
    assert set(bench.relays) == set(lab.relays)
    assert set(bench.probes) == set(lab.probes)
    assert set(bench.vials) == set(lab.vials)
    made_safe = bench.make_safe()
    assert "arm stopped" in made_safe and bench.arduino.called("all_off")
