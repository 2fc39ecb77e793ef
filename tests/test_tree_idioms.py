"""The tree keeps to py_trees' idioms: no behaviour of bt_lab overrides ``tick()``, nothing is patched onto
a node (journaling is a post-tick visitor, resuming is gates the builder adds), and a guard's condition is
a real child that neither stops the child while it waits for a reading nor lets it tick after it failed."""

import ast
import importlib
from pathlib import Path

import py_trees
import pytest
from py_trees.common import Status

from bt_lab.run.journal import JournalRecorder, read_journal
from bt_lab.run.runner import Runner
from bt_lab.testing import make_context, mock_bench, tick_until
from bt_lab.tree.builder import build_tree
from bt_lab.tree.loader import loads_protocol
from bt_lab.tree.replay import Replay, instrument

PACKAGE = Path(__file__).resolve().parents[1] / "bt_lab"


def _classes_defining_tick():
    """(module, class name) of every class in bt_lab whose own body defines ``tick``."""
    for path in sorted(PACKAGE.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef) and any(
                    isinstance(b, (ast.FunctionDef, ast.AsyncFunctionDef)) and b.name == "tick" for b in node.body):
                rel = path.relative_to(PACKAGE.parent).with_suffix("")
                yield ".".join(rel.parts), node.name


def test_no_behaviour_in_bt_lab_overrides_tick():
    offenders = []
    for module, name in _classes_defining_tick():
        cls = getattr(importlib.import_module(module), name, None)
        if isinstance(cls, type) and issubclass(cls, py_trees.behaviour.Behaviour):
            offenders.append(f"{module}.{name}")
    assert offenders == [], f"these behaviours override tick(): {offenders}"


def test_the_scan_sees_every_class_with_a_tick():  # the test above would pass vacuously on a broken scan
    found = {name for _, name in _classes_defining_tick()}
    assert "Runner" in found  # run/runner.py's Runner.tick (not a behaviour)


def _tree(bench, ctx, text):
    return build_tree(loads_protocol("protocol: t\ntree:\n" + text, lab=bench.lab).root, ctx)


RETRY = ("  sequence:\n"
         "    - retry:\n        times: 2\n        do:\n          sequence:\n"
         "            - wait: 1 s\n            - elapsed: 1000 s\n"
         "    - wait: 2 s\n")


def _journaled_run(folder, text, replay=None):
    bench = mock_bench()
    recorder = JournalRecorder(folder, bench.clock, resume=replay is not None)
    ctx = make_context(bench, recorder=recorder)
    ctx.replay = replay
    root = _tree(bench, ctx, text)
    visitor = instrument(root, ctx)
    runner = Runner(root, bench.clock, flush=recorder.flush, visitors=[visitor])
    outcome = runner.run()
    recorder.close()
    return root, outcome


def test_nodes_journal_their_outcome_without_being_patched(tmp_path):
    root, outcome = _journaled_run(tmp_path, RETRY)
    assert outcome.status == "failed"
    for node in root.iterate():
        assert "tick" not in vars(node) and "stop" not in vars(node), f"{node.name} was patched"
    finished = [(e["node_id"], e["status"]) for e in read_journal(tmp_path) if e["event"] == "node_finished"]
    # each node once a round, as it ends, child before parent; the retry's own gates write nothing
    attempt = "root/0/retry"
    assert finished == [(f"{attempt}/0#r0", "SUCCESS"), (f"{attempt}/1#r0", "FAILURE"), (f"{attempt}#r0", "FAILURE"),
                        (f"{attempt}/0#r1", "SUCCESS"), (f"{attempt}/1#r1", "FAILURE"), (f"{attempt}#r1", "FAILURE"),
                        ("root/0", "FAILURE"), ("root", "FAILURE")]
    reasons = {e["node_id"]: e.get("reason") for e in read_journal(tmp_path) if e["event"] == "node_finished"}
    assert reasons["root/0"].startswith("failed 2 attempts")


def test_a_resumed_run_skips_what_finished_without_patching_a_node(tmp_path):
    first = tmp_path / "first"
    _journaled_run(first, RETRY)
    # as if killed after the first attempt: its three outcomes are recorded
    events = read_journal(first)
    cut = next(i for i, e in enumerate(events) if e.get("node_id") == "root/0/retry#r0") + 1
    replay = Replay.from_events(events[:cut])
    again = tmp_path / "again"
    root, outcome = _journaled_run(again, RETRY, replay=replay)
    assert outcome.status == "failed"
    for node in root.iterate():
        assert "tick" not in vars(node) and "stop" not in vars(node), f"{node.name} was patched"
    finished = [e["node_id"] for e in read_journal(again) if e["event"] == "node_finished"]
    assert finished == ["root/0/retry/0#r1", "root/0/retry/1#r1", "root/0/retry#r1", "root/0", "root"]
    # the first attempt's wait was not waited again
    assert [e["wait_id"] for e in read_journal(again) if e["event"] == "wait_started"] == ["root/0/retry/0#r1"]


def test_a_resumed_timeout_that_failed_is_not_run_again(tmp_path):
    text = "  sequence:\n    - selector:\n      - timeout:\n          duration: 5 s\n          do: {wait: 50 s}\n" \
           "      - wait: 1 s\n    - wait: 3 s\n"
    first = tmp_path / "first"
    _journaled_run(first, text)
    events = read_journal(first)
    cut = next(i for i, e in enumerate(events) if e.get("node_id") == "root/0/0") + 1
    again = tmp_path / "again"
    _, outcome = _journaled_run(again, text, replay=Replay.from_events(events[:cut]))
    assert outcome.status == "success"
    assert [e["wait_id"] for e in read_journal(again) if e["event"] == "wait_started"] == ["root/0/1", "root/1"]


def _guarded(latency_s=1.0, temperature=lambda t: 20.0, volume_ml=10):
    bench = mock_bench()
    ctx = make_context(bench)
    ctx.probe_poll_s, ctx.reading_fresh_s = 2.0, 0.0  # the condition reads its probe every 2 s
    thermometer = bench.probes["thermometer"]
    thermometer.values, thermometer.latency_s = temperature, latency_s
    root = _tree(bench, ctx, "  guard:\n    while: {temperature_below: 80 degC}\n    do:\n"
                             f"      dispense: {{reagent: NaOH, volume: {volume_ml} mL}}\n")
    return bench, ctx, root


def test_a_guard_condition_is_a_real_child():
    _bench, ctx, root = _guarded()
    cond = next(n for n, placed in ctx.built if placed.spec.type == "temperature_below")
    assert cond in list(root.iterate())


def test_a_guard_lets_the_child_run_while_its_condition_waits_for_a_reading():
    bench, _ctx, root = _guarded()
    assert tick_until(root, bench.clock) == Status.SUCCESS
    dispenser = bench.dispensers["NaOH"]
    assert dispenser.called("start") == [("start", 10.0)] and not dispenser.called("cancel")
    assert len(bench.probes["thermometer"].called("request")) >= 3  # read again and again meanwhile


def test_a_guard_stops_the_child_without_ticking_it_after_the_condition_failed():
    # the failing reading (asked at 3 s) arrives at 4 s, when the dose would also be complete
    bench, ctx, root = _guarded(temperature=lambda t: 90.0 if t >= 3.5 else 20.0, volume_ml=4)
    assert tick_until(root, bench.clock, Status.FAILURE) == Status.FAILURE
    assert bench.clock.now() == pytest.approx(4.0)
    assert bench.dispensers["NaOH"].called("cancel")  # stopped, not polled to its end once more
    done = [e for e in ctx.recorder.events if e["event"] == "action_finished"]
    assert [(e["ok"], e.get("reason")) for e in done] == [(False, "interrupted")]
    assert root.feedback_message.startswith("guard: ")


def test_a_guard_whose_condition_fails_at_once_never_starts_the_child():
    bench, _ctx, root = _guarded(latency_s=0.0, temperature=lambda t: 90.0)
    assert tick_until(root, bench.clock, Status.FAILURE) == Status.FAILURE
    assert not bench.dispensers["NaOH"].called("start")


def test_the_step_shown_while_a_guard_reads_its_probe_is_the_guarded_child():
    from bt_lab.run.console import tick_status
    from bt_lab.run.runner import running_leaves

    _bench, ctx, root = _guarded()
    root.tick_once()
    cond = next(n for n, placed in ctx.built if placed.spec.type == "temperature_below")
    assert cond.status == Status.RUNNING  # its reading is pending
    assert tick_status(root, 0.0).path == "root/guard"
    assert [leaf.spec.path for leaf in running_leaves(root)] == ["root/guard"]
