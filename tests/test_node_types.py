"""A node type is one record: every registered type builds a behaviour, names itself and is in the schema."""

import dataclasses
import glob
import io
import json
import os

import jsonschema
import py_trees
import pytest
import yaml

from bt_lab.config.lab import load_lab
from bt_lab.learning.synthetic import SKILLS as GENERATED_SKILLS
from bt_lab.testing import make_context, mock_bench
from bt_lab.tree import registry
from bt_lab.tree.builder import build_tree
from bt_lab.tree.context import HasDeadline, RunContext
from bt_lab.tree.loader import loads_protocol, schema_command

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SIM_LAB = os.path.join(ROOT, "devices", "sim_lab.yaml")


@pytest.fixture(scope="module")
def lab():
    return load_lab(SIM_LAB)


@pytest.mark.parametrize("name", sorted(registry.REGISTRY))
def test_every_registered_type_builds_describes_itself_and_is_in_the_schema(name, lab):
    t = registry.REGISTRY[name]
    spec = loads_protocol("protocol: t\ntree:\n" + "".join("  " + line + "\n" for line in t.example.splitlines()),
                          lab=lab).root
    assert spec.type == name
    ctx = RunContext(bench=None, skills=None, panda=None)
    node = build_tree(spec, ctx)
    assert isinstance(node, py_trees.behaviour.Behaviour)
    if spec.kind in ("action", "condition", "skill"):
        assert isinstance(node, HasDeadline)  # the runner asks every leaf when it next needs a tick
    assert ctx.built.of(node).spec is spec and ctx.built.of(node).loops == ()
    shown = t.display_name(spec.params)
    assert shown and "?" not in shown and "None" not in shown
    assert node.name == shown == spec.name  # no label: the record's description names the node
    out = io.StringIO()
    assert schema_command(stdout=out) == 0
    schema = json.loads(out.getvalue())
    assert name in json.dumps(schema)


def test_the_display_names_read_their_parameters(lab):
    root = loads_protocol("protocol: t\ntree:\n  sequence:\n    - dispense: {reagent: NaOH, volume: 4 mL}\n"
                          "    - relay: {name: heater, state: off}\n    - wait: 90 min\n"
                          "    - repeat:\n        until: {ph_at_least: 12}\n        do: {measure: ph}\n"
                          "    - predispense: {reagent: KAuCl4}\n", lab=lab).root
    assert [c.name for c in root.children] == ["dispense 4 mL NaOH", "heater off", "wait 1.5 h",
                                                "repeat until pH >= 12",
                                                f"predispense {lab.dispensers['KAuCl4'].at}"]
    assert root.children[4].params["object"] == lab.dispensers["KAuCl4"].at  # the record's reagent-spout


def test_a_type_without_a_build_is_refused():
    with pytest.raises(ValueError, match="no build factory"):
        registry.register(registry.NodeType("no_build_here", "action", "nothing"))
    assert "no_build_here" not in registry.REGISTRY


def test_the_skill_names_have_one_source():
    assert set(registry.library_skill_names()) == set(GENERATED_SKILLS)
    assert registry.library_skill_names() == GENERATED_SKILLS  # the generator's seeds follow this order
    ctx = make_context(mock_bench())
    assert sorted(ctx.skills.names() if hasattr(ctx.skills, "names") else ctx.skills) == sorted(GENERATED_SKILLS)


def test_a_fallback_reaches_only_its_first_child_on_success(lab):
    root = loads_protocol("protocol: t\ntree:\n  selector:\n    - pick: {object: vial_a_pick}\n"
                          "    - pick: {object: vial_b_pick}\n", lab=lab).root
    assert registry.children_on_success_path(root) == root.children[:1]
    seq = loads_protocol("protocol: t\ntree:\n  sequence:\n    - pick: {object: vial_a_pick}\n"
                         "    - pick: {object: vial_b_pick}\n", lab=lab).root
    assert registry.children_on_success_path(seq) == seq.children


@pytest.mark.parametrize("path", sorted(glob.glob(os.path.join(ROOT, "trees", "*.yaml"))))
def test_the_shipped_trees_validate_against_bt_lab_schema_with_jsonschema(path):
    out = io.StringIO()
    assert schema_command(stdout=out) == 0
    validator = jsonschema.Draft202012Validator(json.loads(out.getvalue()))
    with open(path, encoding="utf-8") as fh:
        errors = [e.message for e in validator.iter_errors(yaml.safe_load(fh))]
    assert errors == []


def test_the_schema_still_refuses_a_bad_name():
    out = io.StringIO()
    schema_command(stdout=out)
    validator = jsonschema.Draft202012Validator(json.loads(out.getvalue()))
    bad = {"protocol": "t", "tree": {"pick": {"object": "has space"}}}
    assert list(validator.iter_errors(bad))
    ok = {"protocol": "t", "subtrees": {"s": {"params": ["vial"], "do": {"pick": {"object": "${vial}_pick"}}}},
          "tree": {"s": {"vial": "vial_a"}}}
    assert [e.message for e in validator.iter_errors(ok)] == []


def test_the_loops_timeouts_and_waits_leave_tick_to_py_trees():
    from bt_lab.tree import control

    for cls in (control.ClockTimeout, control.Retry, control.Repeat, control.RepeatUntil, control.WaitUntil):
        assert all("tick" not in vars(k) for k in cls.__mro__ if k.__module__ == control.__name__), \
            f"{cls.__name__} overrides tick()"


@pytest.mark.parametrize("text", ["repeat:\n    until: {ph_at_least: 12}\n    at_most: 3\n    do: {measure: ph}\n",
                                  "wait:\n    until: {temperature_at_least: 45 degC}\n"])
def test_a_held_condition_is_a_real_child_and_is_not_journaled(text):
    from bt_lab.tree.replay import instrument

    bench = mock_bench()
    ctx = make_context(bench)
    spec = loads_protocol("protocol: t\ntree:\n  " + text, lab=bench.lab).root
    root = build_tree(spec, ctx)
    cond = spec.params["until"]
    node = ctx.built.by_path()[cond.path]
    assert node in list(root.iterate())  # ticked by py_trees, not by hand
    assert ctx.built.of(node).journaled is False
    instrument(root, ctx)
    assert id(node) not in ctx.instrumented and id(root) in ctx.instrumented


def test_a_retry_pause_holds_the_attempt_inside_a_timeout():
    from py_trees.common import Status

    from bt_lab.run.runner import Runner, running_leaves

    bench = mock_bench()
    ctx = make_context(bench)
    spec = loads_protocol("protocol: t\ntree:\n  timeout:\n    duration: 100 s\n    do:\n"
                          "      retry:\n        times: 3\n        pause: 30 s\n        do: {ph_at_least: 14}\n",
                          lab=bench.lab).root
    root = build_tree(spec, ctx)
    runner = Runner(root, bench.clock)
    reads = []
    while runner.tick() == Status.RUNNING:
        reads.append(sum(1 for e in ctx.recorder.events if e.get("source") == "condition"))
        assert all(leaf.name != "pause" for leaf in running_leaves(root))  # a gate is not a step
        runner.wait()
    assert root.status == Status.FAILURE
    # three attempts, 30 s apart, each a probe reading: the pause ticked no attempt
    times = [e["time_s"] for e in ctx.recorder.events if e.get("source") == "condition"]
    assert len(times) == 3 and all(b - a >= 30.0 for a, b in zip(times, times[1:]))
    assert "failed 3 attempts" in runner_reason(root)


def runner_reason(root):
    from bt_lab.run.runner import failure_reason

    return failure_reason(root)


def test_preflight_counts_a_user_type_by_its_record_not_its_name(lab):
    """Pre-flight's volume walk reads the record: a plugin action that ``doses`` a volume parameter is
    counted like a dispense, and a plugin ``loop`` decorator multiplies its body like a repeat."""
    from bt_lab.run.volumes import check_volumes

    drip = registry.NodeType(
        "drip_test", "action", "Delivers `volume` of `reagent` drop by drop.",
        (registry.Param("reagent", "reagent", required=True), registry.Param("volume", "volume", required=True)),
        build=lambda spec, ctx, loops, build_child: py_trees.behaviours.Success(name=spec.name),
        doses="volume")
    again = registry.NodeType(
        "again_test", "decorator", "Runs the child `times` times.",
        (registry.Param("times", "int", required=True, minimum=1), registry.Param("do", "child", required=True)),
        build=lambda spec, ctx, loops, build_child: build_child(spec.children[0], loops), loop=True)
    with pytest.raises(ValueError, match="doses='times' names no volume parameter"):
        registry.register(dataclasses.replace(again, name="bad_dose_test", doses="times"))
    registry.register(drip)
    registry.register(again)
    try:
        text = ("protocol: t\ntree:\n  again_test:\n    times: 3\n    do:\n"
                "      drip_test: {reagent: NaOH, volume: 200 mL}\n")
        check = check_volumes(loads_protocol(text, lab=lab), lab)  # the third round: 50 mL of NaOH left
        assert any("draws 200 mL of NaOH with 50 mL left" in p.message for p in check.problems), check.problems
        twice = check_volumes(loads_protocol(text.replace("times: 3", "times: 2"), lab=lab), lab)
        assert twice.ok, twice.problems
        assert twice.fills["flask"] == pytest.approx(400.0) and twice.reservoirs["NaOH"] == pytest.approx(50.0)
    finally:
        for name in ("drip_test", "again_test"):
            registry.REGISTRY.pop(name, None)


def _succeed(spec, ctx, loops, build_child):
    return py_trees.behaviours.Success(name=spec.name)


@pytest.mark.parametrize("params, kind, why", [
    # the volume may be left out of a node: pre-flight would have no number to count (it raised TypeError)
    ((registry.Param("reagent", "reagent", required=True), registry.Param("volume", "volume")), "action",
     "'volume' is optional"),
    # a reagent that may be left out, or that is not a lab's reagent: the dose went uncounted
    ((registry.Param("reagent", "reagent"), registry.Param("volume", "volume", required=True)), "action",
     "'reagent' is optional"),
    ((registry.Param("reagent", "string", required=True), registry.Param("volume", "volume", required=True)),
     "action", "'reagent' is a string"),
    # a composite that doses: the walk counted its volume and never visited its children
    ((registry.Param("reagent", "reagent", required=True), registry.Param("volume", "volume", required=True),
      registry.Param("children", "children", required=True)), "composite", "a composite"),
])
def test_register_refuses_a_dose_pre_flight_cannot_count(params, kind, why):
    _refused(registry.NodeType("dose_odd_test", kind, "d", params, build=_succeed, doses="volume"), "doses", why)


def _refused(t: registry.NodeType, flag: str, why: str) -> None:
    """``register(t)`` raises a ValueError naming ``flag`` and saying ``why``, and registers nothing."""
    try:
        with pytest.raises(ValueError, match=flag) as info:
            registry.register(t)
        assert why in str(info.value)
    finally:
        assert registry.REGISTRY.pop(t.name, None) is None


@pytest.mark.parametrize("params, kind, why", [
    # times that is not a whole number: int('abc') raised in pre-flight, 2.5 rounds were counted as 2
    ((registry.Param("times", "string", required=True), registry.Param("do", "child", required=True)),
     "decorator", "'times' is a string"),
    ((registry.Param("times", "number", required=True), registry.Param("do", "child", required=True)),
     "decorator", "'times' is a number"),
    ((registry.Param("until", "condition", required=True), registry.Param("at_most", "number"),
      registry.Param("do", "child", required=True)), "decorator", "'at_most' is a number"),
    # a loop that says by neither times nor until how often it runs: counted one round, silently
    ((registry.Param("rounds", "int", required=True), registry.Param("do", "child", required=True)),
     "decorator", "neither"),
    # a loop with no children to run again
    ((registry.Param("times", "int", required=True),), "action", "an action"),
])
def test_register_refuses_a_loop_pre_flight_cannot_count(params, kind, why):
    _refused(registry.NodeType("loop_odd_test", kind, "d", params, build=_succeed, loop=True), "loop", why)


def test_a_loop_given_no_rounds_is_checked_for_one_round_with_a_warning(lab):
    """A plugin loop whose ``times`` and ``until`` are both optional, written with neither: pre-flight counts
    one round (what else could it count) and says so, as it does for ``until`` without ``at_most``."""
    from bt_lab.run.volumes import check_volumes

    again = registry.NodeType(
        "again_maybe_test", "decorator", "d",
        (registry.Param("times", "int", minimum=1), registry.Param("do", "child", required=True)),
        build=lambda spec, ctx, loops, build_child: build_child(spec.children[0], loops), loop=True)
    registry.register(again)
    try:
        text = "protocol: t\ntree:\n  again_maybe_test:\n    do:\n      dispense: {reagent: NaOH, volume: 10 mL}\n"
        check = check_volumes(loads_protocol(text, lab=lab), lab)
        assert check.ok and check.reservoirs["NaOH"] == pytest.approx(440.0)
        assert any("checked for one round only" in w.message for w in check.warnings), check.warnings
    finally:
        registry.REGISTRY.pop("again_maybe_test", None)


@pytest.mark.parametrize("reads", ["skills", "panda"])
def test_a_build_that_reads_the_skills_or_the_arm_is_not_checked_without_them(lab, reads):
    """Like the bench, the skill library and the arm are not open when a protocol is read (validate, run,
    resume) or shown: a plugin build that reads them is not checked so (it was: a names list or None stood
    for them, and 'list' object has no attribute 'get' refused, exit 2, a protocol that runs), and
    ``bt-lab show`` shows the node by its name."""
    from bt_lab.cli import _display_tree

    def build(spec, ctx, loops, build_child):
        getattr(ctx, reads).get("pick") if reads == "skills" else ctx.panda.tcp  # noqa: B018
        return py_trees.behaviours.Success(name=spec.name)

    registry.register(registry.NodeType("reads_robot_test", "action", "d", (registry.Param("x", "string"),),
                                        build=build))
    try:
        text = "protocol: t\ntree:\n  sequence:\n    - reads_robot_test: {x: a}\n    - wait: 2 s\n"
        protocol = loads_protocol(text, lab=lab, skills=["pick", "pour"])
        shown = py_trees.display.unicode_tree(_display_tree(protocol.root))
        assert "reads_robot_test" in shown and "wait 2 s" in shown
    finally:
        registry.REGISTRY.pop("reads_robot_test", None)
