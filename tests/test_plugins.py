"""Node types of the user's own, from outside the package: a protocol's ``plugins:`` and the ``bt_lab.nodes``
entry points. Each case runs ``bt-lab`` in a process of its own, so no test sees another's registrations."""

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-c", "import sys; from bt_lab.cli import main; sys.exit(main())"]
EXAMPLE = ROOT / "docs" / "examples" / "pulse_nodes.py"

def _doc_protocol() -> str:
    """The example protocol of docs/protocols.md ("Node types of your own"): the test runs what the page shows."""
    text = (ROOT / "docs" / "protocols.md").read_text(encoding="utf-8")
    block = text.split("```yaml\n# pulse.yaml, beside pulse_nodes.py\n", 1)[1].split("```", 1)[0]
    return block


PROTOCOL = _doc_protocol()


def bt_lab(*args, env=None, cwd=ROOT):
    return subprocess.run(CLI + list(args), cwd=cwd, capture_output=True, text=True, timeout=300,
                          env={**os.environ, **(env or {})})


def journal(folder: Path) -> list[dict]:
    return [json.loads(line) for line in (folder / "journal.jsonl").read_text().splitlines()]


def test_a_leaf_of_a_module_beside_the_protocol_runs_through_bt_lab_run(tmp_path):
    shutil.copy(EXAMPLE, tmp_path / "pulse_nodes.py")
    (tmp_path / "pulse.yaml").write_text(PROTOCOL)
    done = bt_lab("run", str(tmp_path / "pulse.yaml"), "--out", str(tmp_path / "run"), "--quiet")
    assert done.returncode == 0, done.stderr
    events = journal(tmp_path / "run")
    started = [e for e in events if e["event"] == "action_started" and e["path"] == "root/0"]
    finished = [e for e in events if e["event"] == "action_finished" and e["path"] == "root/0"]
    assert started and finished and started[0]["on"] is True and finished[0]["on"] is False
    assert finished[0]["time"] - started[0]["time"] >= 300.0  # the clock jumped to the leaf's deadline
    names = {e["name"] for e in events if e["event"] == "node_finished"}
    assert "pulse heater for 5 min" in names  # the record's describe names it


def test_a_missing_plugin_module_is_a_located_problem_exit_2(tmp_path):
    (tmp_path / "p.yaml").write_text(PROTOCOL.replace("[pulse_nodes]", "[pulse_nodes, no_such_nodes]"))
    shutil.copy(EXAMPLE, tmp_path / "pulse_nodes.py")
    done = bt_lab("validate", str(tmp_path / "p.yaml"))
    assert done.returncode == 2
    assert f"{tmp_path / 'p.yaml'}:2:24: plugin module 'no_such_nodes' not found" in done.stderr, done.stderr
    assert "Traceback" not in done.stderr


def test_a_plugin_that_registers_a_taken_name_is_a_located_problem(tmp_path):
    (tmp_path / "clash.py").write_text(EXAMPLE.read_text().replace('"pulse", "action"', '"dispense", "action"'))
    (tmp_path / "p.yaml").write_text("protocol: p\nplugins: clash\ntree:\n  wait: 1 s\n")
    done = bt_lab("validate", str(tmp_path / "p.yaml"))
    assert done.returncode == 2
    assert f"{tmp_path / 'p.yaml'}:2:10: plugin module 'clash': node type 'dispense' is already registered" \
        in done.stderr, done.stderr
    assert "Traceback" not in done.stderr


def test_an_entry_point_registers_a_type_for_run_and_schema(tmp_path):
    site = tmp_path / "site"
    (site / "pulse_dist-1.0.dist-info").mkdir(parents=True)
    (site / "pulse_dist-1.0.dist-info" / "METADATA").write_text("Metadata-Version: 2.1\nName: pulse-dist\n"
                                                                "Version: 1.0\n")
    (site / "pulse_dist-1.0.dist-info" / "entry_points.txt").write_text("[bt_lab.nodes]\n"
                                                                        "pulse = pulse_nodes:PULSE\n")
    shutil.copy(EXAMPLE, site / "pulse_nodes.py")
    env = {"PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
    schema = bt_lab("schema", env=env)
    assert schema.returncode == 0 and '"pulse"' in schema.stdout
    (tmp_path / "p.yaml").write_text(PROTOCOL.replace("plugins: [pulse_nodes]\n", ""))
    done = bt_lab("run", str(tmp_path / "p.yaml"), "--out", str(tmp_path / "run"), "--quiet", env=env)
    assert done.returncode == 0, done.stderr
    assert any(e["event"] == "action_finished" and e["path"] == "root/0" for e in journal(tmp_path / "run"))
    without = bt_lab("validate", str(tmp_path / "p.yaml"))  # not installed: the type is unknown
    assert without.returncode == 2 and "pulse" in without.stderr


def _doc_module() -> str:
    """The example module as docs/protocols.md ("Node types of your own") shows it."""
    text = (ROOT / "docs" / "protocols.md").read_text(encoding="utf-8")
    return text.split("### Node types of your own", 1)[1].split("```python\n", 1)[1].split("```", 1)[0]


def test_the_docs_example_copied_as_shown_into_a_fresh_folder_runs(tmp_path):
    """A lab engineer copies the page's module and protocol, exactly, into a folder outside the repository
    (the module shown lacked its imports: NameError: name 'BenchLeaf' is not defined)."""
    (tmp_path / "pulse_nodes.py").write_text(_doc_module())
    (tmp_path / "pulse.yaml").write_text(PROTOCOL)
    done = bt_lab("run", "pulse.yaml", "--out", "run", "--quiet", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert any(e["event"] == "action_finished" and e["path"] == "root/0" for e in journal(tmp_path / "run"))


def _plugin_problem(tmp_path, module: str) -> str:
    """``bt-lab validate`` of a protocol naming the plugin ``module`` (its source): its stderr, exit 2."""
    (tmp_path / "mine.py").write_text(module)
    (tmp_path / "p.yaml").write_text("protocol: p\nplugins: [mine]\ntree:\n  zap: {name: heater}\n")
    done = bt_lab("validate", str(tmp_path / "p.yaml"))
    assert done.returncode == 2, (done.stdout, done.stderr)
    assert "Traceback" not in done.stderr
    return done.stderr


_HEAD = ("from bt_lab.tree.factories import leaf_class\nfrom bt_lab.tree.leaves import BenchLeaf\n"
         "from bt_lab.tree.registry import NodeType, Param, register\n")


def test_a_leaf_class_that_is_not_a_behaviour_is_refused_where_the_plugin_is_named(tmp_path):
    """leaf_class(a plain class): validate said 'valid', and `bt-lab run` opened the bench, then failed with
    exit 1 'children must be behaviours'. Now the plugin's registration is refused, located, exit 2."""
    err = _plugin_problem(tmp_path, _HEAD + "class Zap:\n    def __init__(self, spec, ctx, loops): pass\n"
                          "register(NodeType('zap', 'action', 'x', (Param('name', 'relay', required=True),),"
                          " build=leaf_class(Zap)))\n")
    assert f"{tmp_path / 'p.yaml'}:2:11: plugin module 'mine' failed to import: TypeError: leaf_class(Zap): " \
           "Zap is not a py_trees Behaviour (subclass bt_lab.tree.leaves.BenchLeaf)" in err, err


def test_a_describe_template_naming_a_missing_parameter_is_refused_at_registration(tmp_path):
    """describe='zap {nmae}' showed every node as 'zap ?'; a positional field ('{0}') was an 'internal error'
    at 1:1 of the protocol. Both are refused where the plugin is named."""
    for template, says in (("zap {nmae}", "describe 'zap {nmae}' names 'nmae', which is not a parameter of "
                                          "zap (its parameters: name)"),
                           ("zap {0}", "describe 'zap {0}' has a field without a parameter's name"),
                           ("zap {name", "describe 'zap {name' is not a format template")):
        err = _plugin_problem(tmp_path, _HEAD + "register(NodeType('zap', 'action', 'x', (Param('name', 'relay',"
                              f" required=True),), build=leaf_class(BenchLeaf), describe={template!r}))\n")
        assert f"{tmp_path / 'p.yaml'}:2:11: plugin module 'mine': {says}" in err, err


def test_a_build_that_raises_or_returns_no_behaviour_is_located_at_the_node_and_opens_nothing(tmp_path):
    """A plugin's build() that raised (or returned None): validate said 'valid', and `bt-lab run` opened the
    bench, made a run folder and failed with exit 1. Now both are refused at the node, exit 2, before any
    device is opened (no run folder)."""
    for body, says in (("raise KeyError('nope')", "zap: its node type's build failed: KeyError: 'nope'"),
                       ("return None", "zap: its node type's build returned None, not a py_trees behaviour")):
        (tmp_path / "mine.py").write_text(_HEAD + f"def build(spec, ctx, loops, build_child):\n    {body}\n"
                                          "register(NodeType('zap', 'action', 'x', (Param('name', 'relay', "
                                          "required=True),), build=build))\n")
        (tmp_path / "p.yaml").write_text("protocol: p\nplugins: [mine]\ntree:\n  sequence:\n"
                                         "    - wait: 1 s\n    - zap: {name: heater}\n")
        for command in (["validate", "p.yaml"], ["run", "p.yaml", "--out", "run", "--quiet"]):
            done = bt_lab(*command, cwd=tmp_path)
            assert done.returncode == 2, (command, done.stdout, done.stderr)
            assert f"p.yaml:6:7: {says}" in done.stderr, done.stderr
            assert "Traceback" not in done.stderr
        assert not (tmp_path / "run").exists()


def test_a_leaf_that_looks_its_device_up_when_built_still_runs(tmp_path):
    """The check that builds a plugin's nodes before the run does so without a bench: a leaf that reads the
    bench in its constructor is not refused for that."""
    (tmp_path / "pulse_nodes.py").write_text(EXAMPLE.read_text().replace(
        "    def start(self) -> None:\n        self.relay = self.bench.relays[self.spec.params[\"name\"]]\n",
        "    def __init__(self, spec, ctx, loops=()):\n        super().__init__(spec, ctx, loops)\n"
        "        self.relay = ctx.bench.relays[spec.params[\"name\"]]\n\n    def start(self) -> None:\n"))
    assert "ctx.bench.relays" in (tmp_path / "pulse_nodes.py").read_text()
    (tmp_path / "pulse.yaml").write_text(PROTOCOL)
    assert bt_lab("validate", "pulse.yaml", cwd=tmp_path).returncode == 0
    done = bt_lab("run", "pulse.yaml", "--out", "run", "--quiet", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    # show opens no device: such a node is shown by its name, the rest of the tree as built
    shown = bt_lab("show", "pulse.yaml", cwd=tmp_path)
    assert shown.returncode == 0, shown.stderr
    assert "Traceback" not in shown.stderr
    assert "--> pulse heater for 5 min\n" in shown.stdout, shown.stdout


def test_a_plugin_named_like_a_module_already_imported_is_told_so(tmp_path):
    """`plugins: [csv]` with a csv.py beside the protocol: Python handed back the standard library's csv
    (already imported), nothing registered, and the only word was "unknown node type 'zap'" (and where csv
    was not yet imported, the user's file would have stood in for the standard library's for the whole run).
    Now the plugins entry says so, and to rename the file; likewise for a module already imported from
    elsewhere (bt_lab.py)."""
    for module, says in (("csv", "plugin module 'csv' has the name of a module of Python's standard library"),
                         ("bt_lab", "plugin module 'bt_lab' is another module already imported (from ")):
        (tmp_path / f"{module}.py").write_text(_HEAD + "register(NodeType('zap', 'action', 'x', (Param('name', "
                                               "'relay', required=True),), build=leaf_class(BenchLeaf)))\n")
        (tmp_path / "p.yaml").write_text(f"protocol: p\nplugins: [{module}]\ntree:\n  zap: {{name: heater}}\n")
        done = bt_lab("validate", str(tmp_path / "p.yaml"))
        assert done.returncode == 2
        assert f"p.yaml:2:11: {says}" in done.stderr, done.stderr
        assert f"{tmp_path / (module + '.py')} is not read: give it a name of its own" in done.stderr, done.stderr
        (tmp_path / f"{module}.py").unlink()


def test_a_plugin_leaf_journals_fields_of_its_own_on_its_action(tmp_path):
    """A first plugin leaf that records what it did (`start_action(relay=..., on=True, duration_s=300.0)`):
    the run failed with "EventError: action_started has no field 'duration_s'"; given to finish_action, the
    work was done, then the leaf failed. A user type's own fields now go on its action's journal lines."""
    text = EXAMPLE.read_text()
    text = text.replace("self.start_action(relay=self.relay.name, on=True)",
                        "self.start_action(relay=self.relay.name, on=True, duration_s=float(self.spec.params['duration']))")
    text = text.replace("self.finish_action(relay=self.relay.name, on=False)",
                        "self.finish_action(relay=self.relay.name, on=False, on_for_s=300.0)")
    assert "duration_s=" in text and "on_for_s=" in text
    (tmp_path / "pulse_nodes.py").write_text(text)
    (tmp_path / "pulse.yaml").write_text(PROTOCOL)
    done = bt_lab("run", str(tmp_path / "pulse.yaml"), "--out", str(tmp_path / "run"), "--quiet")
    assert done.returncode == 0, done.stderr
    events = journal(tmp_path / "run")
    started = next(e for e in events if e["event"] == "action_started" and e["path"] == "root/0")
    finished = next(e for e in events if e["event"] == "action_finished" and e["path"] == "root/0")
    assert started["duration_s"] == 300.0 and finished["on_for_s"] == 300.0 and finished["ok"] is True
    report = bt_lab("report", str(tmp_path / "run"))
    assert report.returncode == 0, report.stderr


def test_a_plugin_written_as_a_file_name_is_told_the_module_name(tmp_path):
    """`plugins: [pulse_nodes.py]`: the module was imported (its types registered), then the entry was
    reported 'not found' though the file lay beside the protocol; `./pulse_nodes.py` was 'not a Python module
    name' with no hint. Now both say what to write, and nothing is imported."""
    shutil.copy(EXAMPLE, tmp_path / "pulse_nodes.py")
    for entry in ("pulse_nodes.py", "./pulse_nodes.py", str(tmp_path / "pulse_nodes.py")):
        (tmp_path / "p.yaml").write_text(PROTOCOL.replace("[pulse_nodes]", f"['{entry}']"))
        done = bt_lab("validate", str(tmp_path / "p.yaml"))
        assert done.returncode == 2
        assert f"p.yaml:2:11: plugin '{entry}' is a file name; plugins names a Python module: write " \
               "'pulse_nodes'" in done.stderr, done.stderr


def test_a_describe_function_that_raises_is_a_located_problem_not_a_traceback(tmp_path):
    """describe=lambda p: p['nmae']: `bt-lab run` ended in a traceback (exit 1), validate said 'internal
    error' at 1:1. A describe that raises, or gives no text, is a problem of the node, exit 2."""
    for describe, says in (("lambda p: p['nmae']", "zap: its node type's describe failed: KeyError: 'nmae'"),
                           ("lambda p: None", "zap: its node type's describe gave None, not a text")):
        (tmp_path / "mine.py").write_text(_HEAD + "register(NodeType('zap', 'action', 'x', (Param('name', 'relay',"
                                          f" required=True),), build=leaf_class(BenchLeaf), describe={describe}))\n")
        (tmp_path / "p.yaml").write_text("protocol: p\nplugins: [mine]\ntree:\n  sequence:\n    - zap: {name: heater}\n")
        for command in (["validate", "p.yaml"], ["run", "p.yaml", "--out", "run", "--quiet"]):
            done = bt_lab(*command, cwd=tmp_path)
            assert done.returncode == 2, (command, done.stderr)
            assert f"p.yaml:5:7: {says}" in done.stderr and "Traceback" not in done.stderr, done.stderr


def test_a_broken_entry_point_is_named_with_its_distribution_by_validate_and_schema(tmp_path):
    """One broken ``bt_lab.nodes`` entry point: validate names the distribution that installed it (not only the
    entry point), and ``bt-lab schema`` says so and exits 2 rather than printing a schema without its types."""
    site = tmp_path / "site"
    info = site / "broken_dist-0.3.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-dist\nVersion: 0.3\n")
    (info / "entry_points.txt").write_text("[bt_lab.nodes]\nzap = broken_nodes:ZAP\n")
    (site / "broken_nodes.py").write_text("raise ImportError('needs a driver this machine lacks')\n")
    env = {"PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
    done = bt_lab("validate", str(ROOT / "trees" / "magnetite.yaml"), env=env)
    assert done.returncode == 2, done.stderr
    assert "entry point 'zap = broken_nodes:ZAP'" in done.stderr and "broken-dist 0.3" in done.stderr, done.stderr
    assert "needs a driver this machine lacks" in done.stderr and "Traceback" not in done.stderr
    schema = bt_lab("schema", env=env)
    assert schema.returncode == 2 and schema.stdout == "", schema.stdout[:200]
    assert "broken-dist 0.3" in schema.stderr and "needs a driver this machine lacks" in schema.stderr
    assert "Traceback" not in schema.stderr


def test_a_node_of_a_plugin_that_failed_to_import_says_so_not_did_you_mean(tmp_path):
    """After `plugins: [pulse_nodes]` failed to import, each `pulse` node also said "unknown node type 'pulse'
    (did you mean 'place'?)": a guess that sends a chemist to the wrong fix. It now points at the plugin."""
    (tmp_path / "p.yaml").write_text(PROTOCOL)
    (tmp_path / "pulse_nodes.py").write_text(EXAMPLE.read_text() + "\nraise RuntimeError('half written')\n")
    done = bt_lab("validate", str(tmp_path / "p.yaml"))
    assert done.returncode == 2
    lines = done.stderr.splitlines()
    assert any(":2:11: plugin module 'pulse_nodes' failed to import: RuntimeError: half written" in ln
               for ln in lines), done.stderr
    node = [ln for ln in lines if ":5:7:" in ln]
    assert node == [f"{tmp_path / 'p.yaml'}:5:7: unknown node type 'pulse': the plugin 'pulse_nodes' (line 2) "
                    "could not be imported, and its types may be among them"], done.stderr
    assert "did you mean" not in done.stderr


def test_a_plugin_that_raises_after_registering_leaves_no_type_behind_when_read_again(tmp_path):
    """A module that registered its type and then raised kept the type in the process: read again (validate
    then run in one process, a test suite), the protocol said "node type 'pulse' is already registered"."""
    import pytest

    from bt_lab.config.located import ConfigError
    from bt_lab.tree import registry
    from bt_lab.tree.loader import load_protocol

    (tmp_path / "p.yaml").write_text(PROTOCOL.replace("pulse_nodes", "half_nodes"))
    (tmp_path / "half_nodes.py").write_text(EXAMPLE.read_text() + "\nraise RuntimeError('half written')\n")
    for _ in range(2):
        with pytest.raises(ConfigError) as e:
            load_protocol(str(tmp_path / "p.yaml"))
        messages = [p.message for p in e.value.problems]
        assert messages[0] == "plugin module 'half_nodes' failed to import: RuntimeError: half written", messages
        assert not any("already registered" in m for m in messages)
        assert registry.node_type("pulse") is None


def test_a_leaf_that_acts_without_an_action_kind_fails_saying_what_to_set(tmp_path):
    """A plugin leaf calling start_action with no ``action_kind`` fails its node with a reason that says
    what to set, not a bare AssertionError; the run ends safe, exit 1."""
    source = EXAMPLE.read_text()
    assert '    action_kind = "relay"' in source
    for line in ("",):
        (tmp_path / "pulse_nodes.py").write_text(source.replace('    action_kind = "relay"', line))
        (tmp_path / "pulse.yaml").write_text(PROTOCOL)
        shutil.rmtree(tmp_path / "run", ignore_errors=True)
        done = bt_lab("run", "pulse.yaml", "--out", "run", "--quiet", cwd=tmp_path)
        assert done.returncode == 1, done.stdout + done.stderr
        assert "Traceback" not in done.stderr
        failed = [e for e in journal(tmp_path / "run") if e["event"] == "leaf_failed"]
        assert failed and "PulseLeaf acts (start_action) but names no action_kind" in failed[0]["reason"], failed
        assert "AssertionError" not in failed[0]["reason"]
        assert journal(tmp_path / "run")[-1]["event"] == "safe_state"


def test_a_leaf_that_sets_kind_the_old_name_is_refused_at_validate_not_when_it_first_acts(tmp_path):
    """A leaf written before its action became ``action_kind`` sets ``kind = "relay"``: it passed validate
    and plan and failed hours into the run, when it first acted. Now its module is refused where the
    protocol names it (exit 2, located, nothing run), saying what to write."""
    source = EXAMPLE.read_text()
    (tmp_path / "pulse_nodes.py").write_text(source.replace('    action_kind = "relay"', '    kind = "relay"'))
    (tmp_path / "pulse.yaml").write_text(PROTOCOL)
    for command in (("validate", "pulse.yaml"), ("run", "pulse.yaml", "--out", "run", "--quiet")):
        done = bt_lab(*command, cwd=tmp_path)
        assert done.returncode == 2, done.stdout + done.stderr
        assert "Traceback" not in done.stderr
        assert re.search(r"pulse\.yaml:2:\d+: plugin module 'pulse_nodes' failed to import: TypeError: PulseLeaf "
                         r"sets kind = 'relay', .*write action_kind = 'relay'", done.stderr), done.stderr
    assert not (tmp_path / "run" / "journal.jsonl").exists()
