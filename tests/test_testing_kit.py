"""The testing kit as a user meets it: the examples of docs/testing.md, run as tests, and what the kit
promises: mocks that follow the simulated lab's chemistry, tick_until saying why a tree failed, opt-in
namespaced fixtures."""

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from py_trees.common import Status

from bt_lab.testing import TickFailed, TickTimeout, make_context, mock_bench, tick_until
from bt_lab.tree.leaves import BenchLeaf

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# --8<-- [start:custom-leaf]
class PurgeLine(BenchLeaf):
    """A user's leaf: flush a dispenser's line with `ml` mL into the waste, then switch the heater off."""

    action_kind = "dispense"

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


def test_purge_line(btlab_context, btlab_clock):
    from types import SimpleNamespace

    spec = SimpleNamespace(name="purge NaOH", path="root", type="purge")
    leaf = PurgeLine(spec, btlab_context, "NaOH", 2.0)
    assert tick_until(leaf, btlab_clock) == Status.SUCCESS
    bench = btlab_context.bench
    assert bench.dispensers["NaOH"].called("start") == [("start", 2.0)]
    assert bench.relays["heater"].called("set") == [("set", False)]
    assert btlab_clock.now() == 2.0  # the mock dispenser flows 1 mL/s; the clock jumped straight there
    kinds = [e["event"] for e in btlab_context.recorder.events]
    assert kinds == ["action_started", "action_finished"]
# --8<-- [end:custom-leaf]


def test_mock_bench_has_a_mock_for_every_device_of_the_lab(bench, lab):
    assert set(bench.dispensers) == set(lab.dispensers)
    assert set(bench.relays) == set(lab.relays)
    assert set(bench.probes) == set(lab.probes)
    assert set(bench.vials) == set(lab.vials)
    made_safe = bench.make_safe()
    assert "arm stopped" in made_safe and bench.arduino.called("all_off")


# --8<-- [start:protocol]
from bt_lab.tree.builder import build_tree  # noqa: E402 - docs/testing.md shows this snippet whole, imports first
from bt_lab.tree.loader import load_protocol  # noqa: E402


@pytest.mark.parametrize("tree", ["trees/gold_nanoparticles.yaml", "trees/magnetite.yaml",
                                  "trees/magnetite_ph10.yaml", "trees/pick_pour_place.yaml"])
def test_a_shipped_protocol(btlab_context, btlab_clock, tree):
    protocol = load_protocol(os.path.join(ROOT, tree), lab=btlab_context.bench.lab)
    root = build_tree(protocol.root, btlab_context)
    assert tick_until(root, btlab_clock) == Status.SUCCESS  # a failure raises with the node and its reason
# --8<-- [end:protocol]


def _run_shipped(name):
    bench = mock_bench()
    ctx = make_context(bench)
    root = build_tree(load_protocol(os.path.join(ROOT, "trees", f"{name}.yaml"), lab=bench.lab).root, ctx)
    assert tick_until(root, bench.clock) == Status.SUCCESS
    return bench, ctx


def test_magnetite_on_mocks_heats_to_45_degc_then_titrates_to_ph_12():
    bench, ctx = _run_shipped("magnetite")
    chem = bench.chemistry
    assert chem.added_ml["feso4"] == pytest.approx(100.0)
    assert 200.0 <= chem.added_ml["naoh"] <= 220.0  # the titration model's pH 12, not a constant 7.0
    naoh = bench.dispensers["NaOH"].called("start")
    assert len(naoh) == round(chem.added_ml["naoh"] / 4.0)
    assert chem.ph() >= 12.0
    measured = [e for e in ctx.recorder.events if e["event"] == "measurement"]
    ph = [e["value"] for e in measured if e["kind"] == "ph"]
    temperatures = [e["value"] for e in measured if e["kind"] == "temperature"]
    # the loop's condition reads once before the first dose, then each round's measure
    assert len(ph) == len(naoh) + 1 and np.all(np.diff(ph) > 0) and ph[-1] >= 12.0 > ph[-2]
    assert ph[0] < 3.0  # the acid FeSO4 (its ferric pool) before any base, not a constant 7.0
    assert temperatures[0] == pytest.approx(22.0, abs=0.1) and 45.0 <= temperatures[-1] < 46.0  # heated until 45 degC
    assert not chem.mantle.relay_on and not bench.arduino.relays[0]  # the heater went off at the end
    assert bench.clock.now() > 16 * 60 + 53 * 34  # heating (~16 min), then 53 rounds of dose and mixing


def test_gold_on_mocks_photographs_two_vials_and_the_stirred_one_turns_first():
    bench, ctx = _run_shipped("gold_nanoparticles")
    assert set(ctx.colours) == {"vial_a", "vial_b"}
    for series in ctx.colours.values():
        assert [round(t / 3600.0) for t, _ in series] == [1, 3, 5]
        assert series[-1][1][1] > 45.0  # ruby red at 5 h
    a_1h, b_1h = ctx.colours["vial_a"][0][1], ctx.colours["vial_b"][0][1]
    assert b_1h[1] > a_1h[1] + 15.0  # vial B (stir bar, on the plate) is redder at 1 h
    assert bench.chemistry.vials["vial_a"]["contents"] == {"kaucl4": 4.0, "t-80": 10.0}


def test_mock_camera_frames_have_the_lab_cameras_size_and_show_the_vial_in_view(btlab_bench):
    from bt_lab.drivers.colour import vial_colour

    lab = btlab_bench.lab
    frame = btlab_bench.camera.capture()
    assert frame.shape == (lab.camera.height, lab.camera.width, 3)
    clear = vial_colour(frame, btlab_bench.vials["vial_a"])  # the click point lies on the liquid
    btlab_bench.dispensers["KAuCl4"].start(4.0)
    btlab_bench.clock.advance(4.0)
    assert btlab_bench.dispensers["KAuCl4"].poll()
    yellow = vial_colour(btlab_bench.camera.capture(), btlab_bench.vials["vial_a"])
    assert yellow[2] > clear[2] + 15.0  # b*: the gold salt is yellow


def test_mock_probes_follow_the_titration_and_the_heater(btlab_bench):
    bench, clock = btlab_bench, btlab_bench.clock
    ph, thermometer = bench.probes["ph"], bench.probes["thermometer"]

    def read(probe):
        probe.request()
        clock.advance(probe.latency_s)
        return probe.poll().value

    assert read(ph) == 7.0 and read(thermometer) == pytest.approx(22.0)
    bench.chemistry.delivered("FeSO4", 100.0)
    acid = read(ph)
    bench.chemistry.delivered("NaOH", 100.0)
    assert acid < 3.0 < read(ph) < 12.0
    bench.relays["heater"].set(True)
    clock.advance(600.0)
    warm = read(thermometer)
    assert 30.0 < warm < 45.0
    bench.relays["heater"].set(False)
    clock.advance(600.0)
    assert read(thermometer) < warm


def test_a_scripted_ph_curve_follows_the_base_added():
    bench = mock_bench(ph_curve=lambda naoh_ml: 2.0 + naoh_ml / 10.0)
    bench.dispensers["NaOH"].start(40.0)
    bench.clock.advance(40.0)
    bench.dispensers["NaOH"].poll()
    assert bench.chemistry.ph() == pytest.approx(6.0)


def test_tick_until_names_the_failed_node_and_its_reason(btlab_context, btlab_clock):
    from bt_lab.tree.loader import loads_protocol

    btlab_context.bench.dispensers["T-80"].error = RuntimeError("valve 1 jammed")
    text = ("protocol: p\ntree:\n  sequence:\n    - dispense: {reagent: KAuCl4, volume: 4 mL}\n"
            "    - dispense: {reagent: T-80, volume: 10 mL}\n")
    root = build_tree(loads_protocol(text, lab=btlab_context.bench.lab).root, btlab_context)
    with pytest.raises(TickFailed) as failed:
        tick_until(root, btlab_clock)
    assert failed.value.path == "root/1"
    assert "valve 1 jammed" in failed.value.reason
    assert "root/1" in str(failed.value) and "valve 1 jammed" in str(failed.value)


def test_tick_until_says_when_a_wanted_failure_succeeded_and_what_still_runs(btlab_context, btlab_clock):
    from bt_lab.tree.loader import loads_protocol

    def tree(body):
        return build_tree(loads_protocol("protocol: p\ntree:\n" + body, lab=btlab_context.bench.lab).root,
                          btlab_context)

    with pytest.raises(TickFailed, match="SUCCEEDED.*expected FAILURE"):
        tick_until(tree("  wait: 1 min\n"), btlab_clock, Status.FAILURE)
    with pytest.raises(TickTimeout, match=r"still RUNNING.*running: root/1 \(settle"):
        tick_until(tree("  sequence:\n    - wait: 1 s\n    - wait: {duration: 1 h, label: settle}\n"),
                   btlab_clock, max_time_s=60)


def _pytest_in(tmp_path, conftest, *args):
    (tmp_path / "test_user.py").write_text(textwrap.dedent("""
        def test_uses_the_kit(btlab_bench, btlab_context, btlab_clock):
            assert btlab_context.bench is btlab_bench and btlab_bench.clock is btlab_clock
    """))
    if conftest is not None:
        (tmp_path / "conftest.py").write_text(conftest)
    env = {k: v for k, v in os.environ.items() if k != "PYTEST_ADDOPTS"}
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *args, str(tmp_path)],
                          cwd=tmp_path, capture_output=True, text=True, env=env, timeout=300,
                          check=False)


def test_the_fixtures_are_opt_in_and_namespaced(tmp_path):
    for folder in ("plain", "conftest_opt_in", "command_line"):
        (tmp_path / folder).mkdir()
    alone = _pytest_in(tmp_path / "plain", None)  # bt-lab installed, nothing asked for: no fixtures
    assert alone.returncode != 0 and "fixture 'btlab_bench' not found" in alone.stdout
    available = next(line for line in alone.stdout.splitlines() if "available fixtures:" in line)
    assert "btlab_" not in available and "run_context" not in available and "sim_clock" not in available
    opted = _pytest_in(tmp_path / "conftest_opt_in", 'pytest_plugins = ["bt_lab.testing.fixtures"]\n')
    assert opted.returncode == 0, opted.stdout + opted.stderr
    flagged = _pytest_in(tmp_path / "command_line", None, "-p", "bt_lab.testing.fixtures")
    assert flagged.returncode == 0, flagged.stdout + flagged.stderr
