"""The live console (bt_lab.run.console): fed the journal lines of real runs of the shipped trees on the
simulated lab (magnetite with a pH-probe dropout, gold), and ``--step``'s gate on a real tree and runner."""

import io
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from bt_lab.run.console import Console, StepGate, StepOrder, TickStatus, hms
from bt_lab.run.journal import read_journal
from bt_lab.run.session import RunOptions, parse_fault, run_protocol

ROOT = Path(__file__).resolve().parents[1]
ESC = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")


def _run(folder, tree, *faults):
    options = RunOptions(protocol=str(ROOT / "trees" / tree), out=str(folder),
                         faults=[parse_fault(f) for f in faults])
    outcome, _ = run_protocol(options, out=io.StringIO(), err=io.StringIO())
    assert outcome.status == "success", outcome.reason
    return read_journal(folder)


@pytest.fixture(scope="module")
def magnetite(tmp_path_factory):
    """A real magnetite run whose pH probe drops out at 20 min (the retry's reason, three times)."""
    return _run(tmp_path_factory.mktemp("console") / "magnetite", "magnetite.yaml", "ph-dropout@20min")


@pytest.fixture(scope="module")
def gold(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("console") / "gold", "gold_nanoparticles.yaml")


def feed(events, **kw):
    """Every event into a console on string streams; returns it, its stdout and the status lines seen."""
    out, err = io.StringIO(), io.StringIO()
    console = Console(out=out, err=err, **kw)
    statuses = []
    for e in events:
        console(e)
        statuses.append((e, console.status_line()))
    console.close()
    return console, out.getvalue(), err.getvalue(), statuses


def test_measure_prints_the_ph_and_the_temperature(magnetite):
    _, out, _, _ = feed(magnetite)
    readings = [e for e in magnetite if e["event"] == "measurement" and e.get("kind") == "ph"
                and e.get("source") != "condition"]
    assert len(readings) > 10
    for e in readings:
        line = f"measure ph: pH {e['value']:.2f} at {float(e['temperature_C']):.1f} degC"
        assert line in out


def test_dispense_prints_the_volume_and_the_running_total_per_reagent(magnetite):
    _, out, _, _ = feed(magnetite)
    lines = [line for line in out.splitlines() if "dispense 4 mL NaOH:" in line]
    doses = [e for e in magnetite if e["event"] == "action_finished" and e.get("reagent") == "NaOH"]
    assert len(lines) == len(doses) > 10
    running = 0.0
    for line, e in zip(lines, doses):
        running += e["volume_ml"]
        assert f"{e['volume_ml']:.2f} mL delivered, NaOH total {running:.2f} mL" in line
    assert "FeSO4 total 100.00 mL" in out  # each reagent its own total


def test_a_capture_prints_delta_e_and_the_image_file(gold):
    _, out, _, _ = feed(gold)
    images = [e for e in gold if e["event"] == "action_finished" and e.get("kind") == "image"]
    assert len(images) == 6
    for e in images:
        line = next(line for line in out.splitlines() if e["file"] in line)
        assert f"delta E (CIEDE2000) {e['delta_e']:.1f}" in line
    assert any(e["delta_e"] > 10 for e in images)  # the reaction coloured the vials


def test_a_retry_prints_its_count_and_reason_not_the_leaf_name_again(magnetite):
    _, out, _, _ = feed(magnetite)
    retries = [line for line in out.splitlines() if "retry" in line]
    assert [re.search(r"retry (\d)/5", line).group(1) for line in retries] == ["2", "3", "4"]
    assert all("no reading (BLE link dropout)" in line for line in retries)
    failed = [e for e in magnetite if e["event"] == "node_finished" and e["node"] == "measure"
              and e["status"] == "FAILURE"]
    assert len(failed) == len(retries)


def test_the_heating_wait_shows_its_target_value_and_time_left_not_the_probe_poll(magnetite):
    _, out, _, statuses = feed(magnetite)
    heating = [(e, s) for e, s in statuses if e["event"] == "measurement" and e.get("kind") == "temperature"
               and "heat to 45 degC" in s]
    assert len(heating) > 20
    started = heating[0][0]["time"]
    for e, s in heating:
        assert f"{e['value']:.1f} degC (target 45 degC)" in s
        assert f"at most {hms(started + 7200 - e['time'])} left" in s  # the 2 h timeout, not the 10 s poll
    reached = next(line for line in out.splitlines() if "heat to 45 degC: reached" in line)
    last = [e for e, _ in heating][-1]
    assert f"reached {last['value']:.1f} degC" in reached
    # the time to the target, at the rate of the last minute's readings: within 3 min of when it was
    # reached, from half-way through the heating on
    reached_at = next(e["time"] for e in magnetite if e["event"] == "node_finished" and e["path"] == "root/9")
    for e, s in [(e, s) for e, s in heating[len(heating) // 2:] if e["value"] < 45]:
        h, m, sec = re.search(r"about (\d+):(\d\d):(\d\d\.\d) at \+", s).groups()
        assert abs(e["time"] + int(h) * 3600 + int(m) * 60 + float(sec) - reached_at) < 180


def test_the_status_line_counts_steps_in_the_preflight_order(gold):
    tree = next(e for e in gold if e["event"] == "tree")
    order = StepOrder(tree["nodes"])
    preflight = [e["path"] for e in gold if e["event"] == "preflight"]
    steps = [s.path for s in order.steps]
    assert [p for p in steps if p in preflight] == preflight  # the motions in the pre-flight's order
    _, _, _, statuses = feed(gold)
    seen = [int(re.search(r"step (\d+) of (\d+)", s).group(1)) for e, s in statuses
            if e["event"] == "action_started"]
    assert seen == sorted(seen) and seen[-1] == len(order) == int(re.search(r"of (\d+)", statuses[-1][1]).group(1))


def test_the_eta_of_the_gold_run_is_known_from_the_start(gold):
    """gold: every wait is 'elapsed >= X', so the ETA is no lower bound; at the first motion it is within
    1 % of the real end (the motions' and doses' times are guessed until the run has timed some)."""
    _, _, _, statuses = feed(gold)
    end = gold[-1]["time"]
    first = next(s for e, s in statuses if e["event"] == "action_started")
    eta = re.search(r"ETA (\d+):(\d\d):(\d\d\.\d)(\+?)", first)
    h, m, sec, bound = eta.groups()
    assert bound == ""
    assert abs(int(h) * 3600 + int(m) * 60 + float(sec) - end) < 0.01 * end
    # a status hook's tick moves the clock and the current step
    console = Console(out=io.StringIO(), err=io.StringIO())
    for e in gold[:3]:
        console(e)
    console.status(TickStatus(12.0, "root/0/2", "dispense 4 mL KAuCl4"))
    assert "step 3 of 66" in console.status_line() and "t=0:00:12.0" in console.status_line()
    console.status(TickStatus(3000.0, "root/6/0/until", "elapsed >= 1 h"))  # a condition, ticked
    assert "step 27 of 66" in console.status_line() and "0:10:00.0 left" in console.status_line()


def test_magnetite_eta_is_a_lower_bound_while_a_reading_decides(magnetite):
    _, _, _, statuses = feed(magnetite)
    in_loop = [s for e, s in statuses if e["event"] == "action_started" and "round" in s]
    assert in_loop and all(re.search(r"ETA \S+\+", s) for s in in_loop)


def test_json_writes_every_event_with_exactly_the_journals_fields(gold):
    _, out, err, _ = feed(gold, mode="json")
    lines = out.splitlines()
    assert [json.loads(line) for line in lines] == gold
    assert err == ""


def test_typed_events_print_what_their_journal_lines_print(magnetite, gold):
    """The console matches on the event's type: fed the parsed events (as the journal publishes them), it
    prints the same lines and status lines as fed the journal's dicts."""
    from bt_lab.run import events as ev

    for journal in (magnetite, gold):
        _, out, err, statuses = feed(journal)
        _, typed_out, typed_err, typed_statuses = feed([ev.parse(e) for e in journal])
        assert (typed_out, typed_err) == (out, err)
        assert [s for _, s in typed_statuses] == [s for _, s in statuses]


def test_quiet_prints_only_errors(tmp_path):
    options = RunOptions(protocol=str(ROOT / "trees" / "pick_pour_place.yaml"), out=str(tmp_path / "r"),
                         faults=[parse_fault("robot-stop@2s")])
    outcome, _ = run_protocol(options, out=io.StringIO(), err=io.StringIO())
    assert outcome.status == "failed"
    events = read_journal(tmp_path / "r")
    _, out, err, _ = feed(events, mode="quiet")
    assert out == ""
    lines = err.splitlines()
    assert lines and all("fail" in line or "error" in line for line in lines)
    assert any(outcome.reason.split(":")[0] in line for line in lines)
    _, human, _, _ = feed(events)
    assert len(human.splitlines()) > len(lines)


def test_not_a_terminal_means_no_escape_codes(gold):
    _, out, err, _ = feed(gold)
    assert "\x1b" not in out and "\x1b" not in err
    assert "[0:00:00.0] pick vial_a_pick" in out


def test_the_status_line_is_erased_before_a_log_line_and_drawn_again_after(gold, monkeypatch):
    monkeypatch.setattr("bt_lab.run.console._REDRAW_S", 0.0)
    out = io.StringIO()
    console = Console(out=out, err=io.StringIO(), live=True, color=True)
    for e in gold:
        console(e)
        console.status(TickStatus(e["time"]))
    console.close()
    raw = out.getvalue()
    assert "\x1b[2K" in raw  # the live line is erased ...
    # ... so every log line stands alone: nothing glued before its time stamp or after its text
    text = [ESC.sub("", chunk) for chunk in re.split(r"\r|\n", raw)]
    logs = [t for t in text if re.search(r"\[\d:\d\d:\d\d\.\d\]", t)]
    assert len(logs) == len(console.lines)
    assert all(t.startswith("[") for t in logs)
    assert not any("step " in t for t in logs)
    assert any("step 66 of 66" in t for t in text)  # the status line was drawn


def test_no_color_is_honoured_on_a_terminal(gold, monkeypatch):
    monkeypatch.setenv("NO_COLOR", "1")
    monkeypatch.setattr("bt_lab.run.console._REDRAW_S", 0.0)
    out = io.StringIO()
    console = Console(out=out, err=io.StringIO(), live=True)
    for e in gold:
        console(e)
        console.status(TickStatus(e["time"]))
    console.close()
    colours = [c for c in re.findall(r"\x1b\[([0-9;]*)m", out.getvalue()) if c not in ("", "0")]
    assert colours == []
    monkeypatch.delenv("NO_COLOR")
    out = io.StringIO()
    console = Console(out=out, err=io.StringIO(), live=True)  # the same, without NO_COLOR
    for e in gold:
        console(e)
    console.close()
    assert re.search(r"\x1b\[[0-9;]*3\dm", out.getvalue())  # colours where they are allowed


# -- --step ---------------------------------------------------------------------------------------------


def _tree(protocol_file):
    """A real tree on the simulated bench, built as a run builds it, with its runner."""
    from bt_lab.clock import SimulatedClock
    from bt_lab.config.lab import default_lab_path, load_lab
    from bt_lab.learning import SkillLibrary
    from bt_lab.robot import Panda
    from bt_lab.run.runner import Runner
    from bt_lab.sim.lab import simulated_bench
    from bt_lab.tree.builder import build_tree
    from bt_lab.tree.context import Recorder, RunContext
    from bt_lab.tree.loader import load_protocol

    lab = load_lab(default_lab_path())
    skills = SkillLibrary(None)
    protocol = load_protocol(str(ROOT / "trees" / protocol_file), lab=lab, skills=skills.names())
    clock = SimulatedClock()
    bench = simulated_bench(lab, clock)
    ctx = RunContext(bench=bench, skills=skills, panda=Panda(tcp=lab.robot.tcp), recorder=Recorder())
    root = build_tree(protocol.root, ctx)
    return root, ctx, Runner(root, clock), bench


def test_step_asks_once_per_action_not_once_per_tick():
    root, ctx, runner, bench = _tree("magnetite.yaml")
    asked = []
    gate = StepGate(ctx, root, read_line=lambda: "\n", say=asked.append)
    ctx.recorder.subscribe(gate.on_event)  # the event stream (bt_lab.run.events)
    runner.pause_control = gate
    # a gate that never finds the held leaf would hold the run for ever: give up, and fail, instead
    runner.stop_requested = lambda: gate.stop or runner.ticks > 20_000
    try:
        outcome = runner.run()
    finally:
        bench.close()
    assert outcome.status == "success", (outcome, asked[-1:])
    started = [e for e in ctx.recorder.events if e["event"] == "action_started"]
    assert gate.presses == len(started) > 50
    assert runner.ticks > 4 * gate.presses  # a key press per tick would be many more (381 before)
    names = [a.split("   ")[0] for a in asked]
    assert names[:3] == ["next: pick beaker_pick", "next: predispense feso4_dispenser",
                         "next: dispense 100 mL FeSO4"]
    assert names.count("next: dispense 4 mL NaOH") == sum(e.get("reagent") == "NaOH" for e in started)


def test_step_q_stops_before_the_next_action():
    root, ctx, runner, bench = _tree("pick_pour_place.yaml")
    answers = iter(["\n", "q\n"])
    gate = StepGate(ctx, root, read_line=lambda: next(answers), say=lambda text: None)
    ctx.recorder.subscribe(gate.on_event)  # the event stream (bt_lab.run.events)
    runner.pause_control = gate
    runner.stop_requested = lambda: gate.stop
    try:
        outcome = runner.run()
    finally:
        bench.close()
    assert outcome.status == "aborted"
    started = [e["action_id"] for e in ctx.recorder.events if e["event"] == "action_started"]
    assert started == ["root/0"]  # the pick ran; the pour never started


def test_the_console_follows_a_live_run_through_the_event_stream_and_the_tick_hook(tmp_path):
    """Subscribed to a real journal's stream: json mode gives exactly the journal's lines; the tick hook
    names the running node, so the 2 h heating wait shows its value, target and the timeout's time left."""
    from bt_lab.run.console import tick_status
    from bt_lab.run.journal import JournalRecorder

    _, ctx, runner, bench = _tree("magnetite.yaml")
    recorder = JournalRecorder(tmp_path, runner.clock)
    ctx.recorder = recorder
    as_json, human = io.StringIO(), Console(out=io.StringIO(), err=io.StringIO())
    recorder.subscribe(Console(mode="json", out=as_json, err=io.StringIO()))
    recorder.subscribe(human)
    tree = next(e for e in _run(tmp_path / "ref", "magnetite.yaml") if e["event"] == "tree")
    recorder.event("tree", nodes=tree["nodes"])
    seen = []

    def progress(r):
        human.status(tick_status(r.root, r.clock.now()))
        seen.append(human.status_line())

    runner.progress = progress
    try:
        assert runner.run().status == "success"
    finally:
        bench.close()
        recorder.close()
    assert [json.loads(line) for line in as_json.getvalue().splitlines()] == read_journal(tmp_path)
    heating = [s for s in seen if "root/9/timeout heat to 45 degC" in s]
    assert len(heating) > 20
    assert all(re.search(r"\d+\.\d degC \(target 45 degC\), (about .+, )?at most (1:\d\d:\d\d\.\d|2:00:00\.0) left", s) for s in heating[1:])
    assert all("0:00:10.0 left" not in s for s in seen)  # never the probe's poll
    assert any(line.endswith("relay stir_plate off") for line in human.lines)


def _status_by_a_walk_of_its_own(root, now_s):
    """The status line's node found as tick_status found it before it took the runner's walk: a second
    walk of the whole tree, every tick (the reference the runner's one walk must agree with)."""
    from py_trees.common import Status

    from bt_lab.tree.control import Beside

    stack = [root]
    while stack:
        node = stack.pop()
        if isinstance(node, Beside):
            continue
        if node.children:
            stack.extend(reversed(node.children))
        elif node.status == Status.RUNNING and getattr(node, "spec", None) is not None:
            return TickStatus(now_s, node.spec.path, node.name)
    return TickStatus(now_s)


def test_the_status_hook_takes_the_current_node_from_the_runners_scan_without_walking_the_tree():
    from bt_lab.run.console import tick_status
    from bt_lab.run.runner import Scan

    class Leaf:
        name = "dispense 4 mL NaOH"
        spec = type("Spec", (), {"path": "root/10/repeat/2"})()

        @property
        def children(self):
            raise AssertionError("tick_status walked the tree")

    assert tick_status(Scan([], None, False, Leaf()), 12.0) == TickStatus(12.0, "root/10/repeat/2",
                                                                           "dispense 4 mL NaOH")
    assert tick_status(Scan([], None, False), 12.0) == TickStatus(12.0)


def test_the_runners_walk_finds_the_current_node_a_full_walk_finds_every_tick():
    """magnetite (waits reading a probe, a retry, titrate's loop): the status of the runner's one walk of
    the running part of the tree is that of a walk of the whole tree, at every tick."""
    from bt_lab.run.console import tick_status

    _, _, runner, bench = _tree("magnetite.yaml")
    seen = []

    def progress(r):
        now = r.clock.now()
        assert tick_status(r.scan(), now) == _status_by_a_walk_of_its_own(r.root, now)
        seen.append(tick_status(r.scan(), now).path)

    runner.progress = progress
    try:
        assert runner.run().status == "success"
    finally:
        bench.close()
    assert len(seen) == runner.ticks and any(p and p.endswith("/until") for p in seen)  # a wait's condition
    assert seen.count(None) < len(seen)


def test_a_run_walks_its_tree_once_a_tick_and_the_status_hook_reuses_that_walk(tmp_path, monkeypatch):
    """The runner walks the running part of the tree once a tick (its deadlines, its steps); the console's
    status hook takes the current node from that walk: no second walk of the tree a tick."""
    import bt_lab.run.runner as runner_module
    import bt_lab.run.session as session_module
    from bt_lab.run.runner import Scan

    walks, given = [], []
    scan_tree, tick_status = runner_module.scan_tree, session_module.tick_status

    def counted(root):
        walks.append(root)
        return scan_tree(root)

    def status(scan, now_s):
        given.append(scan)
        return tick_status(scan, now_s)

    monkeypatch.setattr(runner_module, "scan_tree", counted)
    monkeypatch.setattr(session_module, "tick_status", status)
    options = RunOptions(protocol=str(ROOT / "trees" / "pick_pour_place.yaml"), out=str(tmp_path / "r"))
    outcome, _ = run_protocol(options, out=io.StringIO(), err=io.StringIO())
    assert outcome.status == "success" and outcome.ticks > 5
    assert all(isinstance(s, Scan) for s in given)  # the runner's walk, not the tree to walk again
    assert len(given) == outcome.ticks == len(walks)  # one walk a tick, for the runner and the console


# -- through bt-lab run (a subprocess) ------------------------------------------------------------------

CLI = [sys.executable, "-c", "import sys; from bt_lab.cli import main; sys.exit(main())"]


def bt_lab(*args, env=None, **kw):
    return subprocess.run(CLI + list(args), check=False, cwd=ROOT, capture_output=True, text=True, timeout=240,
                          env=env, **kw)


def test_run_json_writes_exactly_the_journal_on_stdout(tmp_path):
    r = bt_lab("run", "trees/pick_pour_place.yaml", "--out", str(tmp_path / "run"), "--json")
    assert r.returncode == 0, r.stderr
    events = [json.loads(line) for line in r.stdout.splitlines()]  # every line is one JSON object
    assert events == read_journal(tmp_path / "run")
    assert events[0]["event"] == "run_started" and events[-1]["event"] == "safe_state"
    assert "success" in r.stderr  # the outcome goes to stderr: stdout is only the events


def test_run_quiet_prints_only_errors_and_the_outcome(tmp_path):
    """--quiet: no console lines; the command's one outcome line (status, reason, folder) stays on stdout."""
    r = bt_lab("run", "trees/pick_pour_place.yaml", "--out", str(tmp_path / "run"), "--quiet")
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines() == [f"success (run clock {_clock(tmp_path / 'run')}) -> {tmp_path / 'run'}"]
    assert r.stderr == ""
    r = bt_lab("run", "trees/pick_pour_place.yaml", "--out", str(tmp_path / "run2"), "--quiet",
               "--fault", "robot-stop@2s")
    assert r.returncode == 1
    assert len(r.stdout.splitlines()) == 1 and r.stdout.startswith("failed: ")
    assert r.stderr and all("fail" in line or "error" in line for line in r.stderr.splitlines())


def _clock(folder):
    return f"{json.loads((folder / 'summary.json').read_text())['durations']['run_clock_s']:.1f} s"


def test_run_piped_output_has_values_and_no_escape_codes(tmp_path):
    r = bt_lab("run", "trees/pick_pour_place.yaml", "--out", str(tmp_path / "run"))
    assert r.returncode == 0, r.stderr
    assert "\x1b" not in r.stdout and "\x1b" not in r.stderr
    assert "[0:00:00.0] pick beaker_pick" in r.stdout


def _on_a_terminal(args, env):
    """bt-lab with stdout and stderr on a pseudo-terminal; everything it wrote."""
    import os
    import pty

    master, slave = pty.openpty()
    proc = subprocess.Popen(CLI + args, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=slave, stderr=slave, env=env)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 65536)
        except OSError:  # the other end closed
            break
        if not data:
            break
        chunks.append(data)
    assert proc.wait(timeout=240) == 0
    os.close(master)
    return b"".join(chunks).decode("utf-8", "replace")


def test_on_a_terminal_colours_unless_no_color_and_the_status_line_is_erased(tmp_path):
    import os

    env = {k: v for k, v in os.environ.items() if k != "NO_COLOR"}
    env.update(TERM="xterm-256color", COLUMNS="120")
    raw = _on_a_terminal(["run", "trees/gold_nanoparticles.yaml", "--out", str(tmp_path / "a")], env)
    assert re.search(r"\x1b\[[0-9;]*3\dm", raw)  # coloured
    assert "step " in ESC.sub("", raw) and "\x1b[2K" in raw  # the status line, erased around log lines
    lines = [ESC.sub("", x) for x in re.split(r"\r\n|\r|\n", raw)]
    assert all(x.startswith("[") for x in lines if re.search(r"\[\d:\d\d:\d\d\.\d\]", x))  # nothing glued
    env["NO_COLOR"] = "1"
    raw = _on_a_terminal(["run", "trees/pick_pour_place.yaml", "--out", str(tmp_path / "b")], env)
    assert [c for c in re.findall(r"\x1b\[([0-9;]*)m", raw) if c not in ("", "0")] == []
    assert "pick beaker_pick" in raw


def test_run_step_advances_one_action_per_key_press(tmp_path):
    r = bt_lab("run", "trees/pick_pour_place.yaml", "--out", str(tmp_path / "run"), "--step", input="\n" * 3)
    assert r.returncode == 0, r.stderr  # three key presses for three motions (the input then ends)
    assert r.stdout.count("[Enter] start it") == 3
    started = [e for e in read_journal(tmp_path / "run") if e["event"] == "action_started"]
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert len(started) == 3 and summary["ticks"] > 3
    r = bt_lab("run", "trees/pick_pour_place.yaml", "--out", str(tmp_path / "run2"), "--step", input="\nq\n")
    assert r.returncode == 1
    assert json.loads((tmp_path / "run2" / "summary.json").read_text())["reason"] == "stopped at a step"
    assert [e["action_id"] for e in read_journal(tmp_path / "run2") if e["event"] == "action_started"] == ["root/0"]


def test_resume_json_writes_this_sessions_events(tmp_path):
    import signal
    import time

    folder = tmp_path / "run"
    proc = subprocess.Popen(CLI + ["run", "trees/magnetite.yaml", "--out", str(folder), "--speed", "100",
                                   "--quiet"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.monotonic()
    while not any(e["event"] == "action_finished" for e in read_journal(folder)):
        assert time.monotonic() - t0 < 120 and proc.poll() is None
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 1
    before = len(read_journal(folder))
    r = bt_lab("resume", str(folder), "--json", "--speed", "1000", "--interrupted", "redo")
    assert r.returncode == 0, r.stderr
    events = [json.loads(line) for line in r.stdout.splitlines()]
    journal = read_journal(folder)
    assert events == journal[len(journal) - len(events):] and len(journal) - len(events) >= before
    assert any(e["event"] == "run_resumed" for e in events)
