"""Issue 9's smaller defects: bounded inputs (speed, seed, counts, durations, flows, the firmware's
watchdog range), files that must be regular and includes that must stay home, safe run folder names,
journal lines of the wrong shape, the live view's server dying with its run, and a signal at any moment."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bt_lab.cli import main
from bt_lab.config.lab import loads_lab
from bt_lab.config.located import ConfigError
from bt_lab.run.journal import read_journal

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-c", "import sys; from bt_lab.cli import main; sys.exit(main())"]
SIM_LAB = (ROOT / "devices" / "sim_lab.yaml").read_text()


def bt_lab(*args, cwd=ROOT, timeout=60):
    return subprocess.run(CLI + list(args), cwd=cwd, capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("speed", ["inf", "nan", "1e-300", "0.001", "1e4", "-3"])
def test_speed_must_be_finite_and_in_range(tmp_path, speed):
    r = bt_lab("run", "trees/pick_pour_place.yaml", "--out", str(tmp_path / "run"), "--speed", speed, "--quiet")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "0.01 to 1000" in r.stderr
    assert not (tmp_path / "run").exists()


def test_a_negative_seed_is_bad_input_not_a_crash(tmp_path):
    r = bt_lab("run", "trees/pick_pour_place.yaml", "--out", str(tmp_path / "run"), "--seed", "-1", "--quiet")
    assert r.returncode == 2 and "Traceback" not in r.stderr and "--seed" in r.stderr


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


@pytest.mark.parametrize("node, where, words", [
    ("repeat: {times: 99999999999999999999, do: {wait: 1 s}}", "3:19", "at most 100000"),
    ("repeat: {until: {ph_at_least: 12}, at_most: 1000000, do: {wait: 1 s}}", "3:47", "at most 100000"),
    ("wait: 100000 h", "3:9", "at most 720 h"),
    ("wait: {until: {temperature_at_least: -300 degC}}", "3:40", "not be less than -273.15"),
    ("dispense: {reagent: NaOH, volume: 1e9 mL}", "3:37", "at most 10000"),
])
def test_counts_durations_and_temperatures_are_bounded(tmp_path, node, where, words, capsys):
    f = write(tmp_path / "p.yaml", f"protocol: p\ntree:\n  {node}\n")
    assert main(["validate", str(f), "--lab", "devices/sim_lab.yaml"]) == 2
    err = capsys.readouterr().err
    assert f"{f}:{where}:" in err and words in err, err


def test_ten_thousand_plain_waits_are_a_valid_protocol(tmp_path, capsys):
    f = write(tmp_path / "many.yaml", "protocol: many\ntree:\n  sequence:\n" + "    - {wait: 1 s}\n" * 10000)
    assert main(["validate", str(f)]) == 0, capsys.readouterr().err


@pytest.mark.parametrize("old, new, where, words", [
    ("watchdog: 2 s", "watchdog: 1 h", "watchdog", "at most 1 min"),
    ("watchdog: 2 s", "watchdog: 0.01 s", "watchdog", "not be less than 0.1 s"),
    ("flow: 0.50 mL/s", "flow: 1e9 mL/s", "flow", "at most 100 mL/s"),
    ("flow: 0.50 mL/s", "flow: 1e-9 mL/s", "flow", "not be less than 0.001 mL/s"),
    ("port: sim ", "port: /dev/ttyNOPE ", "port", "backend: sim uses the in-process emulator"),
])
def test_lab_values_that_failed_only_at_run_time_are_caught_by_load_lab(old, new, where, words):
    assert old in SIM_LAB
    with pytest.raises(ConfigError) as info:
        loads_lab(SIM_LAB.replace(old, new, 1), "lab.yaml")
    text = str(info.value)
    line = next(i + 1 for i, row in enumerate(SIM_LAB.replace(old, new, 1).splitlines()) if new.strip() in row)
    assert f"lab.yaml:{line}:" in text and words in text, text


def test_a_real_backend_refuses_a_simulated_probe():
    text = (ROOT / "devices" / "real_lab.example.yaml").read_text()
    with pytest.raises(ConfigError) as info:
        loads_lab(text.replace("kind: ph,", "kind: ph, driver: sim,", 1) if "kind: ph," in text
                  else text.replace("kind: ph", "kind: ph\n    driver: sim", 1), "real.yaml")
    assert "driver sim needs backend: sim" in str(info.value)


@pytest.mark.parametrize("what", ["protocol", "include"])
def test_a_fifo_is_refused_not_waited_on(tmp_path, what):
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    target = fifo
    if what == "include":
        target = write(tmp_path / "p.yaml", "protocol: p\ninclude: fifo.yaml\ntree:\n  wait: 1 s\n")
    r = bt_lab("validate", str(target), timeout=30)
    assert r.returncode == 2 and "not a regular file" in r.stderr and "Traceback" not in r.stderr


def test_an_include_may_not_leave_the_protocols_folder(tmp_path):
    secret = tmp_path / "secret.yaml"
    secret.write_text("root:x:0:0:root:/root:/bin/bash\n")
    home = tmp_path / "protocols"
    home.mkdir()
    f = write(home / "p.yaml", "protocol: p\ninclude: ../secret.yaml\ntree:\n  wait: 1 s\n")
    r = bt_lab("validate", str(f))
    assert r.returncode == 2 and f"{f}:2:10:" in r.stderr and "leaves the protocol's folder" in r.stderr
    assert "root:x" not in r.stderr and "/bin/bash" not in r.stderr
    r = bt_lab("validate", str(f), "--include-path", str(tmp_path))  # named by the user: read
    assert "leaves the protocol's folder" not in r.stderr


def test_the_default_run_folder_name_is_sanitised(tmp_path):
    text = (ROOT / "trees" / "pick_pour_place.yaml").read_text()
    assert "protocol: pick, pour, place" in text
    f = write(tmp_path / "esc.yaml", text.replace("protocol: pick, pour, place", 'protocol: "x/../../../esc_run"'))
    work = tmp_path / "a" / "b" / "c"
    work.mkdir(parents=True)
    r = bt_lab("run", str(f), "--quiet", "--lab", str(ROOT / "devices" / "sim_lab.yaml"),
               "--skills", str(ROOT / "skills"), cwd=work, timeout=120)
    assert r.returncode == 0, r.stderr
    made = list((work / "runs").iterdir())
    assert len(made) == 1 and (made[0] / "journal.jsonl").exists()
    assert made[0].name.endswith("-x_.._.._.._esc_run") or ".." not in made[0].name.replace("_.._", "_")
    assert [p for p in tmp_path.rglob("*esc_run*") if work / "runs" not in p.parents and p != made[0]] == []


def test_a_too_long_out_name_is_bad_input(tmp_path):
    r = bt_lab("run", "trees/pick_pour_place.yaml", "--out", str(tmp_path / ("x" * 300)), "--quiet")
    assert r.returncode == 2 and "Traceback" not in r.stderr and "longer than the file system allows" in r.stderr


@pytest.mark.parametrize("line", ['[1, 2, 3]', '{"event": null, "time": 3}', '"text"', '{"time": 5}',
                                  '{"event": "action_started", "time": 6}'])
def test_journal_lines_of_the_wrong_shape_are_skipped_like_torn_ones(tmp_path, capsys, line):
    folder = tmp_path / "run"
    assert main(["run", "trees/pick_pour_place.yaml", "--out", str(folder), "--quiet"]) == 0
    lines = (folder / "journal.jsonl").read_text().splitlines()
    (folder / "journal.jsonl").write_text("\n".join(lines[:-3] + [line]) + "\n")  # "killed" near the end
    capsys.readouterr()
    code = main(["resume", str(folder), "--quiet"])
    err = capsys.readouterr().err
    assert code in (0, 3) and "Traceback" not in err, err
    assert main(["report", str(folder)]) == 0
    assert "Traceback" not in capsys.readouterr().err


def _killed_run(tmp_path, capsys) -> tuple[Path, list[str]]:
    folder = tmp_path / "run"
    assert main(["run", "trees/pick_pour_place.yaml", "--out", str(folder), "--quiet"]) == 0
    lines = (folder / "journal.jsonl").read_text().splitlines()[:-3]  # "killed" near the end
    capsys.readouterr()
    return folder, lines


@pytest.mark.parametrize("bad", ["not json at all", '{"time": 5}', "action_id is a number"])
def test_a_bad_line_inside_the_journal_stops_the_resume_located_and_the_journal_is_kept(tmp_path, capsys, bad):
    """Only the last line can be torn by a kill: a bad line before it (a hand edit, a damaged disk) is not
    skipped and the journal not rewritten without it; resume says where, exit 2, and changes nothing."""
    folder, lines = _killed_run(tmp_path, capsys)
    n = next(i for i, line in enumerate(lines) if '"event": "action_started"' in line)
    lines[n] = lines[n].replace('"action_id": "', '"action_id": 7, "x": "') if bad.startswith("action_id") else bad
    text = "\n".join(lines) + "\n"
    (folder / "journal.jsonl").write_text(text)
    code = main(["resume", str(folder), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err, err
    assert f"{folder / 'journal.jsonl'}:{n + 1}:1: " in err, err
    assert (folder / "journal.jsonl").read_text() == text


@pytest.mark.parametrize("line", ['{"time": 1.0, "event": "run_started", "protocol": 5}',
                                  '{"time": 2.0, "event": "motion_path", "action_id": "root/0", "file": 5}',
                                  '{"time": 2.0, "event": "action_finished", "action_id": ["x"], "kind": 3}',
                                  '{"time": 2.0, "event": "measurement", "probe": "ph", "value": "high"}'])
def test_a_journal_field_of_the_wrong_type_is_a_bad_line_not_a_crash(tmp_path, capsys, line):
    folder, lines = _killed_run(tmp_path, capsys)
    (folder / "journal.jsonl").write_text("\n".join(lines[:4] + [line] + lines[4:]) + "\n")
    for command in (["report", str(folder)], ["view", str(folder)], ["resume", str(folder), "--quiet"]):
        code = main(command)
        err = capsys.readouterr().err
        assert code in (0, 2) and "Traceback" not in err, (command, err)
    assert code == 2 and "journal.jsonl:5:1: " in err, err


def test_a_sigterm_just_after_run_started_still_ends_with_safe_state(tmp_path):
    """The signal arrives the moment ``run_started`` is written (a recorder hook sends it to itself)."""
    folder = tmp_path / "run"
    driver = (
        "import os, signal, sys\n"
        "from bt_lab.run import journal\n"
        "original = journal.JournalRecorder.emit\n"
        "def emit(self, event):\n"
        "    written = original(self, event)\n"
        "    if event.EVENT == 'run_started':\n"
        "        os.kill(os.getpid(), signal.SIGTERM)\n"
        "    return written\n"
        "journal.JournalRecorder.emit = emit\n"
        "from bt_lab.cli import main\n"
        "sys.exit(main())\n")
    r = subprocess.run([sys.executable, "-c", driver, "run", "trees/pick_pour_place.yaml", "--out", str(folder),
                        "--quiet"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    events = read_journal(folder)
    assert r.returncode == 1 and events[-1]["event"] == "safe_state", (r.returncode, r.stderr)
    assert any(e["event"] == "run_finished" and e["status"] == "aborted" for e in events)


def children_of(pid: int) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = open(f"/proc/{entry}/stat").read()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry))
    return out


def test_the_live_view_server_dies_with_a_killed_run(tmp_path):
    pytest.importorskip("meshcat")
    folder = tmp_path / "run"
    proc = subprocess.Popen(CLI + ["run", "trees/magnetite.yaml", "--out", str(folder), "--speed", "10",
                                   "--quiet", "--viz"], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.monotonic()
        servers = []
        while time.monotonic() - t0 < 60 and not servers:
            servers = [c for c in children_of(proc.pid)
                       if b"--serve" in open(f"/proc/{c}/cmdline", "rb").read()]
            time.sleep(0.1)
        if not servers:
            pytest.skip("the meshcat server did not start here")
        assert os.getpgid(servers[0]) == os.getpgid(proc.pid)  # in the run's process group
        time.sleep(0.5)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 10 and os.path.exists(f"/proc/{servers[0]}"):
            try:
                os.waitpid(servers[0], os.WNOHANG)
            except ChildProcessError:
                pass
            state = open(f"/proc/{servers[0]}/stat").read().rsplit(")", 1)[1].split()[0] \
                if os.path.exists(f"/proc/{servers[0]}/stat") else "gone"
            if state in ("Z", "gone"):
                break
            time.sleep(0.1)
        alive = os.path.exists(f"/proc/{servers[0]}/stat") and \
            open(f"/proc/{servers[0]}/stat").read().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
        assert not alive, "the meshcat server outlived its run"
    finally:
        if proc.poll() is None:
            proc.kill()
