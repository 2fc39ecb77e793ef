"""issue 13's features used as a careless chemist would: a pipe closed early (| head), Ctrl-C at a --step
prompt, ... Each test is a defect found that way (docs/cli.md, docs/runs.md#the-console)."""

import io
import json
import subprocess
import sys
from pathlib import Path

import pytest

from bt_lab.run.journal import read_journal
from bt_lab.run.session import RunOptions, run_protocol

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-c", "import sys; from bt_lab.cli import main; sys.exit(main())"]


class _ClosesAfter(io.StringIO):
    """A stdout whose reader goes away after ``lines`` lines (``| head -3``): then every write raises."""

    def __init__(self, lines: int, error=BrokenPipeError):
        super().__init__()
        self.left, self.error = lines, error

    def write(self, text):
        if self.left <= 0:
            raise self.error(32, "Broken pipe") if self.error is BrokenPipeError else self.error("no")
        self.left -= text.count("\n")
        return super().write(text)

    def flush(self):
        if self.left <= 0:
            raise self.error(32, "Broken pipe") if self.error is BrokenPipeError else self.error("no")


@pytest.mark.parametrize("mode", ["human", "json"])
def test_a_stdout_closed_early_does_not_stop_the_run(tmp_path, mode):
    """`bt-lab run ... | head -3`: the reader leaving is not a failure of the run; it runs to its end, the
    journal ends with safe_state (it ended with a BrokenPipeError 'failed' run, or without safe_state)."""
    options = RunOptions(protocol=str(ROOT / "trees" / "pick_pour_place.yaml"), out=str(tmp_path / "run"),
                         json=mode == "json")
    outcome, _ = run_protocol(options, out=_ClosesAfter(3), err=io.StringIO())
    assert outcome.status == "success", outcome.reason
    journal = read_journal(tmp_path / "run")
    assert [e["event"] for e in journal[-2:]] == ["run_finished", "safe_state"]
    assert journal[-2]["status"] == "success"


def test_a_console_that_raises_at_the_end_still_leaves_safe_state_last(tmp_path):
    """Whatever a subscriber raises while the run's end is written, safe_state is still the journal's last
    line (the error then goes on up)."""
    options = RunOptions(protocol=str(ROOT / "trees" / "pick_pour_place.yaml"), out=str(tmp_path / "run"))
    with pytest.raises(RuntimeError):
        run_protocol(options, out=_ClosesAfter(3, error=RuntimeError), err=io.StringIO())
    assert read_journal(tmp_path / "run")[-1]["event"] == "safe_state"


@pytest.mark.parametrize("extra", [[], ["--json"]])
def test_bt_lab_run_into_head_exits_with_the_runs_status(tmp_path, extra):
    folder = tmp_path / "run"
    proc = subprocess.Popen(CLI + ["run", "trees/gold_nanoparticles.yaml", "--out", str(folder)] + extra, cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL)
    assert proc.stdout is not None and proc.stderr is not None
    head = [proc.stdout.readline() for _ in range(3)]
    proc.stdout.close()  # head -3 exits
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=240) == 0, err
    assert all(head) and "Traceback" not in err and "Exception ignored" not in err
    journal = read_journal(folder)
    assert journal[-2]["event"] == "run_finished" and journal[-2]["status"] == "success"
    assert journal[-1]["event"] == "safe_state"


def test_a_failed_run_into_head_still_exits_1(tmp_path):
    """The outcome line meeting the closed pipe must not turn a failed run's status into 0."""
    from bt_lab.cli import main

    folder = tmp_path / "run"
    err = io.StringIO()
    status = main(["run", "trees/pick_pour_place.yaml", "--out", str(folder), "--fault", "robot-stop@2s"],
                  out=_ClosesAfter(1), err=err)
    assert status == 1, err.getvalue()
    journal = read_journal(folder)
    assert journal[-2]["status"] == "failed" and journal[-1]["event"] == "safe_state"


def test_ctrl_c_at_a_step_prompt_stops_the_run(tmp_path):
    """Ctrl-C while --step waits for its key press: the run stops there (it was held at a safe point, so
    there is nothing to finish first). It used to do nothing at all: the prompt's read went on blocking."""
    import signal
    import time

    folder = tmp_path / "run"
    proc = subprocess.Popen(CLI + ["run", "trees/pick_pour_place.yaml", "--out", str(folder), "--step"], cwd=ROOT,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    while "[Enter] start it" not in (line := proc.stdout.readline().decode()):
        assert line, proc.stderr.read().decode()
    time.sleep(0.3)  # in the prompt's read now
    proc.send_signal(signal.SIGINT)
    try:
        status = proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise AssertionError("Ctrl-C at the --step prompt did not stop the run") from None
    err = proc.stderr.read().decode()
    assert status == 1 and "Traceback" not in err, err
    journal = read_journal(folder)
    assert not [e for e in journal if e["event"] == "action_started"]  # the held action never started
    assert journal[-2]["event"] == "run_finished" and journal[-2]["status"] == "aborted"
    assert "SIGINT" in journal[-2]["reason"] and journal[-1]["event"] == "safe_state"


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def _current_line(raw: str) -> str:
    """What a terminal shows on its cursor's line after ``raw``: the text after the last newline, carriage
    return or erase-line, without escape codes."""
    import re

    return re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", re.split(r"\n|\r|\x1b\[2K", raw)[-1])


def test_bt_lab_run_into_tee_does_not_glue_log_lines_onto_the_status_line(monkeypatch):
    """`bt-lab run ... | tee run.log` on a terminal: the log goes through the pipe to the same terminal
    the status line is drawn on (stderr). The status line must be off the terminal's line when a log line
    is written, else the log line is glued onto it ('... pick beaker_pick[0:00:04.3] pour flask')."""
    from bt_lab.run.console import Console, TickStatus

    err = _Terminal()
    at_each_log_line: list[str] = []

    class Pipe(io.StringIO):
        def write(self, text):
            at_each_log_line.append(_current_line(err.getvalue()))
            return super().write(text)

    tree = {"event": "tree", "time": 0.0, "nodes": [
        {"path": "root", "parent": None, "type": "sequence", "kind": "composite", "name": "sequence", "params": {}},
        {"path": "root/0", "parent": "root", "type": "pick", "kind": "skill", "name": "pick beaker_pick",
         "params": {"object": "beaker_pick"}},
        {"path": "root/1", "parent": "root", "type": "pour", "kind": "skill", "name": "pour flask",
         "params": {"object": "flask"}}]}
    monkeypatch.setattr("bt_lab.run.console._REDRAW_S", 0.0)  # every status draws
    console = Console(out=Pipe(), err=err)
    console(tree)
    for i, path in enumerate(["root/0", "root/1"]):
        console.status(TickStatus(float(i), path, path))
        assert "step " in _current_line(err.getvalue())  # drawn
        console({"event": "action_started", "time": float(i), "action_id": path, "kind": "motion", "path": path,
                 "skill": "pick", "object": "beaker_pick"})
    console.close()
    assert len(at_each_log_line) >= 2 and all(line == "" for line in at_each_log_line), at_each_log_line


def _nodes(*nodes):
    return {"event": "tree", "time": 0.0, "nodes": [
        {"path": p, "parent": parent, "type": t, "kind": k, "name": name, "role": "child", "params": params}
        for p, parent, t, k, name, params in nodes]}


def _failed_capture(path, t, reason, round_=None):
    node_id = path + (f"#r{round_}" if round_ is not None else "")
    return [{"time": t, "event": "action_started", "action_id": node_id, "kind": "image", "path": path},
            {"time": t, "event": "action_finished", "action_id": node_id, "kind": "image", "path": path,
             "ok": False, "reason": reason},
            {"time": t, "event": "leaf_failed", "path": path, "node": "capture", "reason": reason},
            {"time": t, "event": "node_finished", "node_id": node_id, "path": path, "node": "capture",
             "name": "vial_a", "status": "FAILURE", "reason": reason}]


def test_a_failed_action_is_one_line_not_two():
    """`--fault camera-fail@59min+5min` on the gold tree printed 'capture vial_a failed: CameraError ...'
    twice: once for the action's end, once for the leaf's failure."""
    from bt_lab.run.console import Console

    reason = "CameraError: simulated camera 'wrist': no frame (the camera stopped streaming)"
    out = io.StringIO()
    console = Console(out=out, err=io.StringIO())
    for e in [_nodes(("root", None, "sequence", "composite", "sequence", {}),
                     ("root/0", "root", "capture", "action", "capture vial_a", {"vial": "vial_a"}))]:
        console(e)
    for e in _failed_capture("root/0", 3619.1, reason):
        console(e)
    assert [line for line in out.getvalue().splitlines() if reason in line] == [
        f"[1:00:19.1] capture vial_a failed: {reason}"]


def test_a_failed_action_under_a_retry_prints_retry_n_of_m_and_not_its_name_again():
    """docs/runs.md: a retry prints 'retry N/M: reason' for each failed attempt, not the leaf's name again."""
    from bt_lab.run.console import Console

    reason = "CameraError: no frame"
    out = io.StringIO()
    console = Console(out=out, err=io.StringIO())
    console(_nodes(("root", None, "sequence", "composite", "sequence", {}),
                   ("root/0", "root", "retry", "decorator", "retry", {"times": 3}),
                   ("root/0/0", "root/0", "capture", "action", "capture vial_a", {"vial": "vial_a"})))
    for attempt in range(3):
        for e in _failed_capture("root/0/0", 10.0 * attempt, reason, round_=attempt):
            console(e)
    console({"time": 20.0, "event": "node_finished", "node_id": "root/0", "path": "root/0", "node": "retry",
             "name": "retry", "status": "FAILURE", "reason": f"3 attempts failed: {reason}"})
    lines = [line for line in out.getvalue().splitlines() if reason in line]
    assert lines == [f"[0:00:00.0] capture vial_a: retry 2/3: {reason}",
                     f"[0:00:10.0] capture vial_a: retry 3/3: {reason}",
                     f"[0:00:20.0] retry: 3 attempts failed: {reason}"]


def test_tick_until_with_a_status_that_is_not_a_status_says_so_before_ticking():
    """tick_until(root, clock, status="SUCCESS") ran the whole tree, then raised AttributeError ("'str' object
    has no attribute 'name'") from its own error message."""
    import py_trees
    from py_trees.common import Status

    from bt_lab.clock import SimulatedClock
    from bt_lab.testing import tick_until

    class Counts(py_trees.behaviour.Behaviour):
        def __init__(self):
            super().__init__("counts")
            self.updates = 0

        def update(self):
            self.updates += 1
            return Status.SUCCESS

    leaf = Counts()
    with pytest.raises(TypeError, match=r"status must be a py_trees Status .*got 'SUCCESS'"):
        tick_until(leaf, SimulatedClock(), status="SUCCESS")  # type: ignore[arg-type]
    assert leaf.updates == 0  # said before anything ran
    assert tick_until(leaf, SimulatedClock()) == Status.SUCCESS and leaf.updates == 1


@pytest.mark.parametrize("in_the_way, kind", [("skills", "file"), ("trees/magnetite.yaml", "folder"),
                                              ("README.md", "folder")])
def test_init_force_over_something_in_the_way_names_it_and_writes_nothing(tmp_path, in_the_way, kind):
    """`bt-lab init DIR --force` where DIR/skills is a file said 'DIR: Not a directory' after writing half the
    project (devices/ was written)."""
    from bt_lab.cli import main

    project = tmp_path / "proj"
    target = project / in_the_way
    if kind == "file":
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text("mine")
    else:
        target.mkdir(parents=True)
    before = sorted(p.relative_to(project) for p in project.rglob("*"))
    out, err = io.StringIO(), io.StringIO()
    assert main(["init", str(project), "--force"], out=out, err=err) == 2
    assert err.getvalue().startswith(f"bt-lab init: {target}: ") and "Traceback" not in err.getvalue()
    assert ("a folder" if kind == "folder" else "not a folder") in err.getvalue()
    assert sorted(p.relative_to(project) for p in project.rglob("*")) == before  # nothing written


def test_step_with_stdin_closed_stops_at_the_first_action_as_at_the_end_of_the_input(tmp_path):
    """`bt-lab run --step <&-`: no input at all is the end of the input (docs/runs.md: it stops the run);
    it failed with "AttributeError: 'NoneType' object has no attribute 'readline'"."""
    import shlex

    folder = tmp_path / "run"
    command = " ".join(shlex.quote(a) for a in CLI + ["run", "trees/pick_pour_place.yaml", "--out", str(folder),
                                                         "--step"])
    r = subprocess.run(["sh", "-c", command + " <&-"], cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert r.returncode == 1 and "Error" not in r.stdout + r.stderr, r.stdout + r.stderr
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["status"] == "aborted" and summary["reason"] == "stopped at a step"
    assert read_journal(folder)[-1]["event"] == "safe_state"


def test_run_with_stdout_closed_runs_to_its_end(tmp_path):
    """`bt-lab run ... >&-` (a launcher that gives no stdout): it died at import with a traceback (py_trees
    reads sys.stdout.encoding), before the run folder was made."""
    import shlex

    folder = tmp_path / "run"
    command = " ".join(shlex.quote(a) for a in CLI + ["run", "trees/pick_pour_place.yaml", "--out", str(folder)])
    r = subprocess.run(["sh", "-c", command + " >&-"], cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    journal = read_journal(folder)
    assert journal[-2]["status"] == "success" and journal[-1]["event"] == "safe_state"


def test_a_fault_the_run_never_reached_is_said(tmp_path):
    """`--fault camera-fail@1h` on a 17 s run: the run succeeded and said nothing, as if the camera had
    been failed and the tree had ridden it out."""
    options = RunOptions(protocol=str(ROOT / "trees" / "pick_pour_place.yaml"), out=str(tmp_path / "run"),
                         faults=[("camera-fail", 3600.0)])
    out = io.StringIO()
    outcome, _ = run_protocol(options, out=out, err=io.StringIO())
    assert outcome.status == "success"
    [missed] = [e for e in read_journal(tmp_path / "run") if e["event"] == "fault_unavailable"]
    assert missed["fault"] == "camera-fail" and "1:00:00.0" in missed["reason"] and "ended" in missed["reason"]
    assert any("fault camera-fail not injected" in line for line in out.getvalue().splitlines())


def test_a_quantity_past_its_bound_is_told_the_bound_with_its_unit(tmp_path):
    """`wait: 31 days` said 'must be at most 2.592e+06, got 31 days', and the lab's `timing: {probe_poll: 2
    days}` 'must be at most 86400': a bound without its unit. Bounds are written as quantities."""
    from bt_lab.config.lab import loads_lab
    from bt_lab.config.located import ConfigError
    from bt_lab.tree.loader import loads_protocol

    def message(load, text):
        with pytest.raises(ConfigError) as e:
            load(text)
        return e.value.problems[0].message

    assert message(loads_protocol, "tree:\n  wait: 31 days\n") == \
        "wait duration must be at most 720 h, got 31 days"
    assert message(loads_protocol, "tree:\n  temperature_below: -300 degC\n") == \
        "temperature_below value must not be less than -273.15 degC, got -300 degC"
    assert message(loads_protocol, "tree:\n  dispense: {reagent: NaOH, volume: 11 L}\n") == \
        "dispense volume must be at most 10000 mL, got 11 L"
    lab = (ROOT / "devices" / "sim_lab.yaml").read_text()
    assert message(lambda t: loads_lab(t, "lab.yaml"), lab + "timing: {probe_poll: 2 days}\n") == \
        "timing probe_poll must be at most 24 h, got 2 days"


def test_a_wait_reads_its_probe_every_poll_whatever_the_freshness(tmp_path):
    """The lab's `timing: {reading_fresh: 1 h}` (longer than probe_poll, 10 s): a `wait: {until:
    {temperature_at_least: 45 degC}}` with the heater on reused its first reading (22 degC) for an hour, two
    readings in all, and let the flask heat to 79 degC before it saw 45. A condition never judges again the
    reading it failed on: the wait reads the probe every probe_poll, as with the default freshness."""
    lab = tmp_path / "lab.yaml"
    lab.write_text((ROOT / "devices" / "sim_lab.yaml").read_text() + "timing: {reading_fresh: 1 h}\n")
    protocol = tmp_path / "heat.yaml"
    protocol.write_text("protocol: heat\ntree:\n  sequence:\n    - relay: {name: heater, state: on}\n"
                        "    - wait: {until: {temperature_at_least: 45 degC}}\n"
                        "    - relay: {name: heater, state: off}\n")
    outcome, folder = run_protocol(RunOptions(protocol=str(protocol), lab=str(lab), out=str(tmp_path / "run"),
                                              quiet=True), out=io.StringIO(), err=io.StringIO())
    assert outcome.status == "success", outcome.reason
    readings = [e for e in read_journal(folder) if e["event"] == "measurement" and e.get("source") == "condition"]
    assert len(readings) > 10
    assert readings[-1]["value"] < 50.0, readings[-1]  # it saw 45 degC when the flask got there
