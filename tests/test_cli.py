"""The bt-lab command: --help/--version, show, schema, --step, --realtime, the progress line, skills."""

import io
import json
import subprocess
import sys
from pathlib import Path

from bt_lab import __version__
from bt_lab.cli import main
from bt_lab.clock import SimulatedClock
from bt_lab.run.runner import Progress, Runner
from bt_lab.testing import make_context, mock_bench
from bt_lab.tree.builder import build_tree
from bt_lab.tree.loader import loads_protocol

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-c", "import sys; from bt_lab.cli import main; sys.exit(main())"]


def run(*args, **kw):
    return subprocess.run(CLI + list(args), cwd=ROOT, capture_output=True, text=True, timeout=120, **kw)


def test_help_and_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"bt-lab {__version__}"
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for command in ("run", "validate", "schema", "show", "plan", "resume", "skills"):
        assert command in out
    assert main(["no-such-command"]) == 2


def test_show_prints_the_tree_and_dot(capsys):
    assert main(["show", "trees/magnetite.yaml"]) == 0
    out = capsys.readouterr().out
    assert "dispense 4 mL NaOH" in out and "retry" in out
    assert main(["show", "trees/magnetite.yaml", "--dot"]) == 0
    dot = capsys.readouterr().out
    assert dot.lstrip().startswith("digraph") and "dispense 4 mL NaOH" in dot


def test_schema_is_json_with_every_node_type(capsys):
    assert main(["schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    text = json.dumps(schema)
    for node in ("sequence", "dispense", "ph_at_least", "pour", "repeat", "guard"):
        assert node in text


def test_step_holds_before_each_action(tmp_path):
    """--step (bt_lab.run.console.StepGate): a key press per world-changing action; the wait between the
    two relays runs without one."""
    proto = tmp_path / "p.yaml"
    proto.write_text("protocol: p\ntree:\n  sequence:\n    - relay: {name: heater, state: on}\n"
                     "    - wait: 10 s\n    - relay: {name: heater, state: off}\n")
    r = run("run", str(proto), "--out", str(tmp_path / "run"), "--step", input="\n" * 2)
    assert r.returncode == 0, r.stderr
    prompts = [line for line in r.stdout.splitlines() if "[Enter] start it" in line]
    assert [p.split("   ")[0] for p in prompts] == ["next: heater on", "next: heater off"]
    assert "wait 10 s: waiting 0:00:10.0" in r.stdout
    r = run("run", str(proto), "--out", str(tmp_path / "run2"), "--step", input="q\n")
    assert r.returncode == 1  # stopped at a step: aborted, the bench made safe
    assert json.loads((tmp_path / "run2" / "summary.json").read_text())["status"] == "aborted"


def test_realtime_uses_the_wall_clock(tmp_path):
    proto = tmp_path / "p.yaml"
    proto.write_text("protocol: p\ntree:\n  wait: 1.5 s\n")
    r = run("run", str(proto), "--out", str(tmp_path / "run"), "--realtime", "--quiet")
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["durations"]["wall_s"] >= 1.5


def test_progress_shows_the_leaf_the_time_and_the_time_left():
    clock = SimulatedClock()
    bench = mock_bench(clock=clock)
    ctx = make_context(bench)
    root = build_tree(loads_protocol("protocol: p\ntree:\n  sequence:\n    - wait: {duration: 1 h, label: settle}\n",
                                     lab=bench.lab).root, ctx)
    out, err = io.StringIO(), io.StringIO()
    progress = Progress(clock, out=out, err=err, live=True)
    runner = Runner(root, clock, progress=progress)
    runner.tick()
    clock.advance_to(600)
    progress._last_draw = 0.0
    runner.tick()
    assert "[0:00:00.0] settle" in out.getvalue()
    assert "t=0:10:00.0" in err.getvalue() and "settle" in err.getvalue() and "0:50:00.0 left" in err.getvalue()


def test_skills_commands(tmp_path, capsys):
    assert main(["skills", "list"]) == 0
    out = capsys.readouterr().out
    for name in ("pick", "place", "pour", "predispense", "postdispense", "stirrer", "view"):
        assert name in out
    assert main(["skills", "learn", str(tmp_path / "nothing")]) == 2


def test_validate_checks_skill_names_against_the_library(tmp_path, capsys):
    proto = tmp_path / "p.yaml"
    proto.write_text("protocol: p\ntree:\n  stirrer: {object: stir_plate, skill: stirer_fast}\n")
    assert main(["validate", str(proto)]) == 2
    err = capsys.readouterr().err
    assert f"{proto}:3:" in err and "stirer_fast" in err and "stirrer" in err
