"""The simulated world persists like a physical one (``bt_lab.sim.persistence``): ``snapshot()`` / ``restore()``, the state
file written after every change (``persist_to``, atomically), and a magnetite run killed with SIGKILL in
its titration loop and resumed from its folder."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from bt_lab.clock import SimulatedClock
from bt_lab.config.lab import load_lab
from bt_lab.config.labware import VESSELS
from bt_lab.config.located import ConfigError
from bt_lab.sim import persistence
from bt_lab.sim.chemistry import TitrationModel
from bt_lab.sim.lab import simulated_bench
from bt_lab.sim.reservoir import drain_volume_ml
from bt_lab.sim.world import POUR_TILT_RAD, SimWorld

ROOT = Path(__file__).resolve().parents[1]
SIM_LAB = ROOT / "devices" / "sim_lab.yaml"
MAGNETITE = ROOT / "trees" / "magnetite.yaml"
DOSE_ML = 4.0  # the magnetite tree's NaOH addition


@pytest.fixture(scope="module")
def lab():
    return load_lab(str(SIM_LAB))


def top_down_tool(point):
    """A tool pose at ``point`` (m), the tool's z axis pointing down (a top-down grasp)."""
    tool = np.diag([1.0, -1.0, -1.0, 1.0])
    tool[:3, 3] = point
    return tool


def rot_x(angle):
    c, s = math.cos(angle), math.sin(angle)
    r = np.eye(4)
    r[1:3, 1:3] = [[c, -s], [s, c]]
    return r


def carry_to(world, name, base_point):
    """Move the held ``name`` upright so that its base is at ``base_point`` (a top-down grasp)."""
    grasp = np.asarray(base_point, dtype=float) + [0.0, 0.0, world.things[name].vessel.grasp_height_m]
    world.arm_moved(top_down_tool(grasp))
    return top_down_tool(grasp)


def pick(world, name):
    world.gripper("close", top_down_tool(world.things[name].grasp_point))
    assert world.held == name


def put_down(world, name, place):
    tool = carry_to(world, name, world.lab.pose(place)[:3, 3])
    world.gripper("open", tool)
    assert world.held is None and world.at(name) == place


def pour_into_flask(world):
    """Tilt the held beaker past 90 deg with its lip above the flask's mouth, then upright again."""
    beaker = world.things["beaker"]
    tool_now = top_down_tool(beaker.grasp_point)
    offset = np.linalg.inv(tool_now) @ beaker.pose  # tool_T_beaker, as the world holds it
    tilted = rot_x(math.radians(100.0))
    z = tilted[:3, 2]
    down = np.array([0.0, 0.0, -1.0])
    rim = down - float(down @ z) * z
    lip = VESSELS["beaker"].height_m * z + 0.5 * VESSELS["beaker"].diameter_m * rim / np.linalg.norm(rim)
    tilted[:3, 3] = world.things["flask"].mouth + [0.0, 0.0, 0.06] - lip
    world.arm_moved(tilted @ np.linalg.inv(offset))
    assert world.things["beaker"].tilt_rad >= POUR_TILT_RAD
    carry_to(world, "beaker", world.lab.pose("beaker_pick")[:3, 3] + [0.0, 0.0, 0.05])


def deliver(world, reagent, volume_ml):
    world.valve_opened(reagent, world.clock.now())
    world.delivered(reagent, volume_ml, world.clock.now())


def build_a_busy_world(lab, clock):
    """FeSO4 poured into the flask and titrated part way, the heater on; two gold vials, the stirred one
    on the stir plate, the other still in the hand."""
    world = SimWorld(lab, clock)
    pick(world, "beaker")
    carry_to(world, "beaker", lab.pose("feso4_dispenser")[:3, 3] - [0.0, 0.0, 0.20])
    deliver(world, "FeSO4", 100.0)
    pour_into_flask(world)
    put_down(world, "beaker", "beaker_pick")
    world.relay_changed("heater", True, clock.now())
    clock.advance(600.0)
    deliver(world, "NaOH", 60.0)  # the NaOH spout drips into the flask
    for vial in ("vial_b", "vial_a"):
        pick(world, vial)
        for reagent, ml in (("KAuCl4", 4.0), ("T-80", 10.0)):
            carry_to(world, vial, lab.pose(lab.dispensers[reagent].at)[:3, 3] - [0.0, 0.0, 0.09])
            deliver(world, reagent, ml)
        if vial == "vial_b":
            put_down(world, "vial_b", "vial_b_stand")  # on the stir plate
            world.relay_changed("stir_plate", True, clock.now())
            world.knob_turned(on=True)
        clock.advance(900.0)
    carry_to(world, "vial_a", [0.45, -0.15, 0.12])  # held above the bench
    return world


def observe(world):
    return {
        "contents": {n: world.contents(n) for n in world.containers},
        "poses": {n: world.pose(n) for n in world.things},
        "at": {n: world.at(n) for n in world.things},
        "held": world.held,
        "ph": world.ph("flask"),
        "temperature": world.temperature_c("flask"),
        "colours": {v: world.colour_lab(v) for v in ("vial_a", "vial_b")},
        "stirred": {v: world.stirred(v) for v in ("vial_a", "vial_b")},
    }


def assert_same(a, b):
    assert a["contents"].keys() == b["contents"].keys()
    for name in a["contents"]:
        assert a["contents"][name] == pytest.approx(b["contents"][name], rel=1e-12), name
        np.testing.assert_allclose(a["poses"][name], b["poses"][name], atol=1e-12)
    assert a["at"] == b["at"] and a["held"] == b["held"] and a["stirred"] == b["stirred"]
    assert a["ph"] == pytest.approx(b["ph"], abs=1e-9)
    assert a["temperature"] == pytest.approx(b["temperature"], abs=1e-9)
    for vial in a["colours"]:
        np.testing.assert_allclose(a["colours"][vial], b["colours"][vial], atol=1e-6)


# ----------------------------------------------------------------------------------------------


def test_snapshot_round_trip_continues_like_an_uninterrupted_world(lab):
    clock = SimulatedClock()
    world = build_a_busy_world(lab, clock)
    saved_at = clock.now()
    state = json.loads(json.dumps(persistence.snapshot(world), allow_nan=False))  # JSON all the way
    assert state["time_s"] == saved_at and state["held"] == "vial_a"

    # The resumed clock starts at the journal's last time, a little after the save.
    clock.advance(5.0)
    resumed_clock = SimulatedClock(start=clock.now())
    restored = SimWorld(lab, resumed_clock)
    persistence.restore(restored, state)
    before = observe(world)
    assert_same(before, observe(restored))
    assert before["stirred"] == {"vial_a": False, "vial_b": True} and before["held"] == "vial_a"
    assert 5.0 < before["ph"] < 12.0 and before["temperature"] > 30.0  # part-titrated, heating

    # Both worlds live on through the same events: the held vial is put down, the stirrer goes off.
    for w, c in ((world, clock), (restored, resumed_clock)):
        c.advance(600.0)
        put_down(w, "vial_a", "vial_a_stand")
        c.advance(1800.0)
        w.relay_changed("stir_plate", False, c.now())
        w.relay_changed("heater", False, c.now())
        c.advance(3600.0)
        deliver(w, "NaOH", 160.0)
    after = observe(world)
    assert_same(after, observe(restored))
    assert after["ph"] > 12.0 and after["temperature"] < before["temperature"]
    # the colour moved on, the stirred vial further (so the comparison above had something to compare)
    progress = {v: np.linalg.norm(np.subtract(after["colours"][v], before["colours"][v])) for v in after["colours"]}
    assert progress["vial_b"] > progress["vial_a"] > 1.0
    assert restored.log[-1]["event"] == "added" and any(e["event"] == "restored" for e in restored.log)


def test_restore_refuses_a_foreign_or_broken_state(lab, tmp_path):
    world = SimWorld(lab, SimulatedClock())
    state = persistence.snapshot(world)
    with pytest.raises(ValueError, match="things differ"):
        persistence.restore(world, dict(state, things={k: v for k, v in state["things"].items() if k != "beaker"}))
    with pytest.raises(ValueError, match="not a saved simulated world"):
        persistence.restore(world, {"format": "something else"})
    bad = tmp_path / "sim_state.json"
    bad.write_text('{"format": "bt-lab simulated world",\n "version": 1,\n "things": [oops]}\n')
    with pytest.raises(ConfigError) as err:
        persistence.restore_from_file(world, bad)
    assert str(err.value).startswith(f"{bad}:3:")
    with pytest.raises(ConfigError, match="cannot read"):
        persistence.restore_from_file(world, tmp_path / "missing.json")


def wait_until(predicate, what, timeout_s=5.0):
    end = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < end, f"timed out waiting for {what}"
        time.sleep(0.002)


def test_a_bench_restored_mid_dispense_has_the_arm_reservoirs_and_relays_of_the_killed_one(lab, tmp_path):
    """Bench A is 'killed' with a valve open (its state file is taken as it was); bench B restores it.
    A then goes on uninterrupted; B must agree with it."""
    state_file = tmp_path / "sim_state.json"
    a = simulated_bench(lab, SimulatedClock(), seed=3)
    try:
        persistence.persist_to(a.world, state_file)
        robot = a.robot
        q_goal = robot.q() + np.array([0.15, -0.1, 0.1, 0.1, 0.0, 0.1, -0.15])
        robot.start(np.linspace(robot.q(), q_goal, 4), events=[(3, "close")])
        while robot.poll().running:
            a.clock.advance_to(robot.next_deadline())
        assert robot.gripper_width() == pytest.approx(0.0)
        a.relays["heater"].set(True)
        a.clock.advance(900.0)
        naoh = a.dispensers["NaOH"]
        planned_s = naoh.open_time_s(DOSE_ML)
        naoh.start(DOSE_ML)
        wait_until(lambda: a.world.reservoirs["NaOH"].is_open, "the NaOH valve to open")
        opened = json.loads(state_file.read_text())["open_valves"]["NaOH"]
        a.clock.advance(0.4 * planned_s)
        killed = state_file.read_text()  # SIGKILL here: this is what the folder holds
        persistence.persist_to(a.world, None)
        killed_at = a.clock.now()

        # uninterrupted, A's valve closes by the firmware's timer
        a.clock.advance_to(opened["closes_at_s"] + 1.0)
        wait_until(lambda: not a.world.reservoirs["NaOH"].is_open, "the NaOH valve to close")
        a.clock.advance_to(killed_at + 120.0)
        a_flask, a_temp = a.world.contents("flask"), a.world.temperature_c("flask")
        a_fill = a.world.reservoirs["NaOH"].volume_ml
    finally:
        a.close()

    state = json.loads(killed)
    assert state["reservoirs"]["NaOH"]["open"] and state["relays_on"]["heater"]
    assert opened["closes_at_s"] == pytest.approx(opened["opened_at_s"] + planned_s, abs=2e-3)
    b = simulated_bench(lab, SimulatedClock(start=killed_at), seed=3)
    try:
        persistence.restore_from_file(b.world, _write(tmp_path, killed))
        np.testing.assert_allclose(b.robot.q(), q_goal, atol=1e-9)
        assert b.robot.gripper_width() == pytest.approx(0.0)
        # the open valve delivered its whole timed opening, into the flask, as A's did
        assert b.world.contents("flask") == {"NaOH": pytest.approx(a_flask["NaOH"], rel=1e-9)}
        assert a_flask["NaOH"] == pytest.approx(DOSE_ML, rel=0.05)
        full = drain_volume_ml(state["reservoirs"]["NaOH"]["volume_ml"], opened["closes_at_s"] - opened["opened_at_s"],
                               b.world.reservoirs["NaOH"].flow_ml_per_s, b.world.reservoirs["NaOH"].at_volume_ml)
        assert b.world.reservoirs["NaOH"].volume_ml == pytest.approx(full, rel=1e-9) == pytest.approx(a_fill, rel=1e-9)
        # the fresh board's relays are off (as the watchdog leaves a real one); switched on again it heats on
        assert not b.world.relays_on["heater"] and not b.world.things["flask"].mantle.relay_on
        b.relays["heater"].set(True)
        assert b.world.things["flask"].mantle.relay_on
        b.clock.advance_to(killed_at + 120.0)
        # equal but for when the dose's cold liquid was mixed in (the mantle mixes it at the clock's now)
        assert b.world.temperature_c("flask") == pytest.approx(a_temp, abs=0.02)
        assert b.world.temperature_c("flask") > 30.0
        # the arm moves on from where it stood
        b.robot.start(np.linspace(b.robot.q(), b.robot.q() - 0.1, 3))
        while b.robot.poll().running:
            b.clock.advance_to(b.robot.next_deadline())
        assert b.robot.poll().done
    finally:
        b.close()


def _write(folder: Path, text: str) -> Path:
    path = folder / "killed_state.json"
    path.write_text(text)
    return path


def test_the_state_file_is_whole_after_every_change_and_throttled_while_the_arm_moves(lab, tmp_path):
    state_file = tmp_path / "sim_state.json"
    world = SimWorld(lab, SimulatedClock())
    kept = persistence.persist_to(world, state_file)
    assert json.loads(state_file.read_text())["held"] is None

    torn, reads, stop = [], [0], threading.Event()

    def reader():
        while not stop.is_set():
            try:
                json.loads(state_file.read_text())
                reads[0] += 1
            except json.JSONDecodeError as exc:
                torn.append(str(exc))

    thread = threading.Thread(target=reader)
    thread.start()
    try:
        for k in range(100):  # every one an action's end: each is written at once
            world.knob_turned(on=k % 2 == 0)
            assert json.loads(state_file.read_text())["knob_angle_rad"] == (
                pytest.approx(-math.pi / 2) if k % 2 == 0 else 0.0)
        pick(world, "vial_a")
        assert json.loads(state_file.read_text())["held"] == "vial_a"
        writes_before, t0 = kept.writes, time.monotonic()
        for k in range(400):  # carried about: many rows, few writes
            carry_to(world, "vial_a", [0.40 + 0.0002 * k, -0.2, 0.15])
        elapsed = time.monotonic() - t0
        assert kept.writes - writes_before <= 2 + elapsed / kept.min_interval_s
        put_down(world, "vial_a", "vial_a_stand")  # the release is written at once, whatever the throttle
        saved = json.loads(state_file.read_text())
        assert saved["held"] is None and saved["things"]["vial_a"]["at"] == "vial_a_stand"
    finally:
        stop.set()
        thread.join()
    assert not torn and reads[0] > 10
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sim_state.json"]  # no temporary file left


# ---------------------------------------------------------------------------------------------- end to end

CLI = "from bt_lab.cli import main; raise SystemExit(main())"


def _journal(folder: Path) -> list[dict]:
    events = []
    for line in (folder / "journal.jsonl").read_text(encoding="utf-8").splitlines():
        try:
            events.append(json.loads(line))
        except json.JSONDecodeError:  # the line the kill tore
            pass
    return events


def _titration(folder: Path) -> list[dict]:
    with open(folder / "data" / "titration.csv", newline="", encoding="utf-8") as fh:
        return [{"ml": float(r["total_dispensed_ml"]), "ph": float(r["measured_pH"])} for r in csv.DictReader(fh)]


def _saved_world(folder: Path) -> dict:
    return json.loads((folder / "sim_state.json").read_text())


def _flask_truth(folder: Path) -> tuple[float, float, list[float]]:
    """(NaOH mL in the flask, its true pH, the clock times NaOH reached it) from the saved simulated world."""
    world = _saved_world(folder)
    flask = world["things"]["flask"]
    titration = flask["titration"]
    arrivals = [e["time_s"] for e in world["log"] if e["event"] == "added" and e.get("into") == "flask"
                and e.get("source") == "dispenser NaOH"]
    return (flask["contents"].get("NaOH", 0.0), TitrationModel(**titration["model"]).ph(titration["naoh_added_ml"]),
            arrivals)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait()


def test_a_magnetite_run_killed_in_its_titration_loop_resumes_and_finishes(tmp_path, request):
    from bt_lab.run.session import Interrupted, resume_run

    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    # the uninterrupted run, on a simulated clock, goes on alongside
    reference_folder = tmp_path / "reference"
    reference = subprocess.Popen([sys.executable, "-c", CLI, "run", str(MAGNETITE), "--out", str(reference_folder),
                                  "--quiet"], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    request.addfinalizer(lambda: _stop(reference))
    killed = tmp_path / "killed"
    with open(tmp_path / "killed.err", "wb") as err:
        proc = subprocess.Popen([sys.executable, "-c", CLI, "run", str(MAGNETITE), "--out", str(killed),
                                 "--speed", "1000", "--quiet"], cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=err)
    request.addfinalizer(lambda: _stop(proc))
    journal = killed / "journal.jsonl"
    deadline = time.monotonic() + 60.0
    while True:  # until the titration loop has done a few rounds
        if journal.exists() and '"check_id": "root/10/until#r3"' in journal.read_text():
            break
        assert proc.poll() is None, f"the run ended before its titration: {(tmp_path / 'killed.err').read_text()}"
        assert time.monotonic() < deadline, "the titration loop never started"
        time.sleep(0.005)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    at_kill = _journal(killed)
    assert not any(e["event"] in ("run_finished", "safe_state") for e in at_kill), "killed too late"
    assert (killed / "sim_state.json").exists(), \
        "run_protocol does not persist the simulated world (bt_lab.sim.persistence.persist_to) into the run folder"
    naoh_at_kill, ph_at_kill, arrivals = _flask_truth(killed)
    assert naoh_at_kill >= 3 * DOSE_ML * 0.95 and ph_at_kill < 12.0

    # The operator looks at the flask: an interrupted dose that is in it is done, one that is not is redone.
    try:
        outcome, _ = resume_run(killed, quiet=True)
        interrupted = None
    except Interrupted as exc:
        # a dose whose NaOH reached the flask after it started, or whose valve was open (the firmware times
        # the opening itself and finishes it)
        flowing = _saved_world(killed)["open_valves"]
        in_flask = [a for a in exc.actions if a.get("kind") == "dispense"
                    and (a.get("reagent") in flowing or any(t >= a["time"] for t in arrivals))]
        interrupted = "done" if in_flask and len(in_flask) == len(exc.actions) else "redo"
        outcome, _ = resume_run(killed, interrupted=interrupted, quiet=True)
    print(f"killed at t={at_kill[-1]['time']:.0f} s after {at_kill[-1]['event']}; interrupted: {interrupted}")
    assert outcome.status == "success", outcome.reason

    reference_output = reference.communicate(timeout=120)[0].decode()
    assert reference.returncode == 0, reference_output
    ref_rows, rows = _titration(reference_folder), _titration(killed)
    ref_naoh, _, _ = _flask_truth(reference_folder)

    events = _journal(killed)
    assert events[-1]["event"] == "safe_state"
    assert any(e["event"] == "run_resumed" for e in events)
    # pH 12 reached, by the probe and in the flask's truth
    naoh_end, ph_end, _ = _flask_truth(killed)
    assert rows[-1]["ph"] >= 12.0 and ph_end >= 12.0
    # as much NaOH as an uninterrupted run, by the journal; and in the flask what the journal says (no dose
    # lost or doubled: the true flow is the reference run's, same seed)
    assert abs(rows[-1]["ml"] - ref_rows[-1]["ml"]) <= 2 * DOSE_ML
    # An opening sent in the kill's serial round trip and never confirmed is named (unconfirmed_ml), not
    # counted (docs/runs.md): the flask may hold up to that much more than the journal says.
    unsure = sum(float(e.get("unconfirmed_ml", 0.0)) for e in events if e["event"] == "dispense_cancelled")
    expected = rows[-1]["ml"] * ref_naoh / ref_rows[-1]["ml"]
    assert expected - 0.5 * DOSE_ML <= naoh_end <= expected + unsure + 0.5 * DOSE_ML, (naoh_end, expected, unsure)
    # every dispense finished exactly once (or was marked done)
    marked = {e["action_id"] for e in events if e["event"] == "interrupted_marked_done"}
    finished: dict[str, int] = {}
    for e in events:
        if e["event"] == "action_finished" and e.get("kind") == "dispense" and e.get("ok", True):
            finished[e["action_id"]] = finished.get(e["action_id"], 0) + 1
    started = {e["action_id"] for e in events if e["event"] == "action_started" and e.get("kind") == "dispense"}
    assert all(n == 1 for n in finished.values()), {a: n for a, n in finished.items() if n != 1}
    assert started == set(finished) | marked and not (set(finished) & marked)
    # one row per dose: strictly increasing volumes, no duplicate, no gap of more than one dose
    steps = np.diff([r["ml"] for r in rows])
    assert rows[0]["ml"] == 0.0 and rows[1]["ml"] == pytest.approx(DOSE_ML, abs=0.01)  # the 0 mL row first
    assert np.all(steps > 0) and np.all(steps <= DOSE_ML + 0.01), steps
