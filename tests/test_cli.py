"""The bt-lab command: --help/--version, show, schema, --step, --realtime, the progress line, skills."""

import json
import subprocess
import sys
from pathlib import Path

from bt_lab import __version__
from bt_lab.cli import main

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-c", "import sys; from bt_lab.cli import main; sys.exit(main())"]


def run(*args, timeout=120, **kw):
    return subprocess.run(CLI + list(args), cwd=ROOT, capture_output=True, text=True, timeout=timeout, **kw)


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


def test_bt_lab_alone_exits_2_with_usage(capsys):
    assert main([]) == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: bt-lab") and "say which command" in err
    r = run()
    assert r.returncode == 2 and "usage: bt-lab" in r.stderr and "Traceback" not in r.stderr


def test_validate_schema_report_view_are_subcommands_of_the_one_parser(tmp_path, capsys):
    for command in ("validate", "schema", "report", "view", "init"):
        assert main([command, "--help"]) == 0
        assert capsys.readouterr().out.startswith(f"usage: bt-lab {command}")
    assert main(["validate"]) == 2 and "usage: bt-lab validate" in capsys.readouterr().err
    assert main(["validate", "trees/magnetite.yaml", "--no-such-option"]) == 2
    assert "unrecognized arguments: --no-such-option" in capsys.readouterr().err
    # files after the options still count (as the old validate's intermixed parsing)
    assert main(["validate", "trees/magnetite.yaml", "--lab", "devices/sim_lab.yaml",
                 "trees/pick_pour_place.yaml"]) == 0
    assert "valid: 2 files" in capsys.readouterr().out
    assert main(["report", str(tmp_path)]) == 2 and "bt-lab report:" in capsys.readouterr().err
    assert main(["view", str(tmp_path)]) == 2 and "not a run folder" in capsys.readouterr().err
    assert main(["schema", "--lab", "devices/sim_lab.yaml"]) == 0
    assert "node_pick" in json.loads(capsys.readouterr().out)["$defs"]


HEAVY = ("pinocchio", "cv2", "coal", "ruckig", "matplotlib")


def _imported_by(*argv):
    code = ("import sys\nfrom bt_lab.cli import main\ncode = main(sys.argv[1:])\n"
            f"print(' '.join(m for m in {HEAVY + ('pint', 'numpy')!r} if m in sys.modules))\nsys.exit(code)\n")
    r = subprocess.run([sys.executable, "-c", code, *argv], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return set(r.stdout.split("\n")[-2].split())


def test_validate_imports_no_heavy_module():
    assert _imported_by("validate", "trees/magnetite.yaml") == set()  # pint neither (its units are FAST_UNITS), nor numpy
    # with a lab the labware's overlap check needs coal; still no kinematics, vision or plotting
    assert _imported_by("validate", "trees/gold_nanoparticles.yaml", "trees/magnetite.yaml",
                        "trees/pick_pour_place.yaml", "--lab", "devices/sim_lab.yaml") <= {"coal", "numpy"}
    assert _imported_by("schema") == set()


def test_init_writes_a_starter_project_and_refuses_a_non_empty_folder(tmp_path, capsys):
    project = tmp_path / "proj"
    assert main(["init", str(project)]) == 0
    assert f"cd {project} && bt-lab run trees/magnetite.yaml" in capsys.readouterr().out
    assert (project / "devices" / "sim_lab.yaml").read_bytes() == (ROOT / "devices" / "sim_lab.yaml").read_bytes()
    assert sorted(p.name for p in (project / "trees").iterdir()) == sorted(
        p.name for p in (ROOT / "trees").glob("*.yaml"))
    shipped = sorted(p.name for p in (ROOT / "skills").iterdir() if p.is_dir())
    assert sorted(p.name for p in (project / "skills").iterdir()) == shipped
    for skill in shipped:
        shipped_skill = (ROOT / "skills" / skill / "skill.json").read_bytes()
        assert (project / "skills" / skill / "skill.json").read_bytes() == shipped_skill
    assert "bt-lab run trees/magnetite.yaml" in (project / "README.md").read_text()
    # not empty: refused, exit 2, nothing changed; --force writes the starter files over, keeps the rest
    (project / "trees" / "magnetite.yaml").write_text("edited")
    (project / "notes.txt").write_text("mine")
    assert main(["init", str(project)]) == 2
    assert "not empty" in capsys.readouterr().err
    assert (project / "trees" / "magnetite.yaml").read_text() == "edited"
    assert main(["init", str(project), "--force"]) == 0
    assert (project / "trees" / "magnetite.yaml").read_bytes() == (ROOT / "trees" / "magnetite.yaml").read_bytes()
    assert (project / "notes.txt").read_text() == "mine"
    (tmp_path / "file").write_text("x")
    assert main(["init", str(tmp_path / "file")]) == 2 and "not a directory" in capsys.readouterr().err


def test_a_project_made_by_init_runs_with_its_own_lab_and_skills(tmp_path):
    project = tmp_path / "proj"
    assert main(["init", str(project)]) == 0
    lab = project / "devices" / "sim_lab.yaml"
    lab.write_text(lab.read_text().replace("objects:", "objecs:", 1))  # the project's lab is the one read
    r = subprocess.run(CLI + ["validate", "trees/pick_pour_place.yaml", "--lab", "devices/sim_lab.yaml"],
                       cwd=project, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "devices/sim_lab.yaml:" in r.stderr and "objects" in r.stderr
    r = subprocess.run(CLI + ["run", "trees/pick_pour_place.yaml", "--quiet"], cwd=project, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 2 and str(lab) in r.stderr, r.stderr  # the default lab is ./devices/sim_lab.yaml


def test_resume_runs_at_the_simulated_clocks_full_speed_unless_speed_is_given_again(tmp_path):
    """(Issue 13: a resume inherited the killed run's --speed, so a resumed simulated run slept.)"""
    import signal
    import time

    from bt_lab.run.journal import read_journal

    proto = tmp_path / "p.yaml"
    proto.write_text("protocol: p\ntree:\n  sequence:\n    - relay: {name: heater, state: on}\n"
                     "    - wait: 2 h\n    - relay: {name: heater, state: off}\n")
    folder = tmp_path / "run"
    proc = subprocess.Popen(CLI + ["run", str(proto), "--out", str(folder), "--speed", "1", "--quiet"], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 60 and not any(e["event"] == "action_finished" for e in read_journal(folder)):
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    # at the inherited 1x the 2 h wait would outlast the timeout; at the simulated clock's speed it jumps
    r = subprocess.run(CLI + ["resume", str(folder), "--quiet"], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["status"] == "success" and summary["durations"]["run_clock_s"] >= 7200


def test_a_scaled_run_counts_no_compute_time_as_lab_time(tmp_path):
    """(Issue 13: at --speed 600 the gold run took 18390 s of lab time against 18032 s: the wall time of
    planning and ticking counted 600-fold.) Two waits of 5 min are 600 s of lab time, exactly."""
    proto = tmp_path / "p.yaml"
    proto.write_text("protocol: p\ntree:\n  sequence:\n    - wait: 5 min\n    - wait: 5 min\n")
    r = run("run", str(proto), "--out", str(tmp_path / "run"), "--speed", "600", "--quiet")
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["durations"]["run_clock_s"] == 600.0


def test_a_scaled_run_moves_on_when_a_leaf_is_not_ready_at_its_own_deadline(tmp_path):
    """A 0.9 s wait, then a pH read of 1 s latency: the probe's deadline is 0.9 + 1.0 = 1.9 s, but at 1.9
    its poll saw 1.9 - 0.9 = 0.9999999999999999 < 1.0 and said not yet; the runner asked the scaled clock
    to sleep until 1.9, which is now, so the clock never moved and the run spun at 100% CPU for ever."""
    proto = tmp_path / "p.yaml"
    proto.write_text("protocol: p\ntree:\n  sequence:\n    - wait: {duration: 0.9 s}\n"
                     "    - measure: {probe: ph}\n")
    try:
        r = run("run", str(proto), "--out", str(tmp_path / "run"), "--speed", "60", "--quiet", timeout=60)
    except subprocess.TimeoutExpired:
        raise AssertionError("a --speed 60 run of a 2 s protocol did not end within 60 s") from None
    assert r.returncode == 1, r.stderr  # the simulated flask is empty: the measure fails, as without --speed
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["durations"]["run_clock_s"] < 10
