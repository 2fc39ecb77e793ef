"""The soak of issue 9: seeded combinations of kill -9, SIGTERM, injected faults, concurrent starts and
resumes of magnetite, each checked against the invariants:

- every action finishes at most once;
- the journal (``tree.ledger``), ``data/titration.csv``, ``summary.json`` and the simulated world (its
  reservoirs' true outflow) agree on every volume to 0.01 mL (the dispensers here are perfectly
  calibrated, so that the world's true flow is the model's: with the default +-2 % calibration error a
  real bench has, the world differs by that error; a dose cut by a lost board is an estimated upper
  bound: the world may have less; an opening sent and never confirmed when the run died is named
  ``unconfirmed_ml`` and not counted: the world may have it, unless the seeded operator marks the dose
  done, which counts it as ``assumed_ml``: the world may then lack it);
- the journal's last line is ``safe_state``;
- no traceback.

A short set runs by default; ``pytest --soak`` runs the long one (36 combinations)."""

import csv
import json
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bt_lab.run.journal import read_journal
from bt_lab.tree.ledger import dispensed
from bt_lab.tree.replay import Replay

ROOT = Path(__file__).resolve().parents[1]
#: the bt-lab command with the simulated dispensers perfectly calibrated (a setting of the simulator)
DRIVER = ("import sys, bt_lab.sim.lab as L; L.simulated_bench.__kwdefaults__['flow_error'] = 0.0\n"
          "from bt_lab.cli import main; sys.exit(main())\n")
CLI = [sys.executable, "-c", DRIVER]
KINDS = ("kill", "kill-chain", "sigterm", "fault", "concurrent-run", "concurrent-resume")


class Soak:
    def __init__(self, folder: Path, seed: int):
        self.folder = folder
        self.rng = random.Random(seed)
        self.stderr: list[str] = []

    def start(self, *args):
        return subprocess.Popen(CLI + list(args), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                text=True)

    def finish(self, proc, timeout=240) -> int:
        _, err = proc.communicate(timeout=timeout)
        self.stderr.append(err)
        return proc.returncode

    def run(self, *extra):
        return self.start("run", "trees/magnetite.yaml", "--out", str(self.folder), "--quiet", *extra)

    def resume(self, *extra):
        return self.start("resume", str(self.folder), "--quiet", *extra)

    def kill_after(self, proc, actions: int, sig=signal.SIGKILL) -> None:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 120 and proc.poll() is None and sum(
                e["event"] == "action_started" for e in read_journal(self.folder)) < actions:
            time.sleep(0.005)
        time.sleep(self.rng.uniform(0.0, 0.05))
        if proc.poll() is None:
            proc.send_signal(sig)
        self.finish(proc)

    def decision(self) -> list[str]:
        """What an operator who looked at the bench says about the actions the journal shows cut: a cut
        dose is done, the rest, or redone (seeded); a cut motion or relay switch is redone."""
        cut = Replay.from_events(read_journal(self.folder)).interrupted
        if not cut:
            return []
        choice = self.rng.choice(["done", "rest", "redo"]) if all(e.get("kind") == "dispense" for e in cut) \
            else "redo"
        return ["--interrupted", choice]

    def resume_to_the_end(self, speed="1000") -> int:
        code = self._resume_to_the_end(speed)
        assert code in (0, 1), (code, self.stderr[-1])
        return code

    def _resume_to_the_end(self, speed) -> int:
        for _ in range(6):
            proc = self.resume("--speed", speed)
            code = self.finish(proc)
            if code != 3:
                return code
            code = self.finish(self.resume("--speed", speed, *self.decision()))
            if code != 3:
                return code
        raise AssertionError("resume kept asking")


def scenario(soak: Soak, kind: str) -> None:
    rng = soak.rng
    if kind == "kill":
        soak.kill_after(soak.run("--speed", "600"), rng.randint(1, 60))
        soak.resume_to_the_end()
    elif kind == "kill-chain":
        first = rng.randint(1, 30)
        soak.kill_after(soak.run("--speed", "600"), first)
        for _ in range(rng.randint(1, 2)):
            first += rng.randint(2, 15)
            proc = soak.resume("--speed", "600", *soak.decision())
            soak.kill_after(proc, first)
        soak.resume_to_the_end()
    elif kind == "sigterm":
        soak.kill_after(soak.run("--speed", "600"), rng.randint(1, 60), sig=signal.SIGTERM)
        soak.resume_to_the_end()
    elif kind == "fault":
        fault = rng.choice(["serial-disconnect", "ph-dropout", "robot-stop"])
        at = rng.uniform(0.0, 3000.0)
        code = soak.finish(soak.run("--fault", f"{fault}@{at:.0f}s"))
        assert code in (0, 1)
        if code == 1 and read_journal(soak.folder)[-2].get("status") == "aborted":
            soak.resume_to_the_end()
    elif kind == "concurrent-run":
        procs = [soak.run("--speed", "600") for _ in range(2)]
        codes = sorted(soak.finish(p) for p in procs)
        assert codes == [0, 2], codes
    elif kind == "concurrent-resume":
        soak.kill_after(soak.run("--speed", "600"), rng.randint(5, 60))
        ended = read_journal(soak.folder)[-1]["event"] == "safe_state"  # it finished before the kill
        procs = [soak.resume("--speed", "1000", "--interrupted", "rest") for _ in range(2)]
        codes = sorted(soak.finish(p) for p in procs)
        assert codes == [2, 2] if ended else (2 in codes and codes != [2, 2]), codes
        if 3 in codes:  # (rest applies to doses; a cut motion asks again)
            soak.resume_to_the_end()


def check_invariants(soak: Soak) -> dict:
    folder = soak.folder
    for err in soak.stderr:
        assert "Traceback" not in err, err
    events = read_journal(folder)
    assert events[-1]["event"] == "safe_state"
    done = [e["action_id"] for e in events if e["event"] == "action_finished" and e.get("ok")]
    assert len(done) == len(set(done)), "an action finished twice"
    totals, _ = dispensed(events)
    summary = json.loads((folder / "summary.json").read_text())["results"]
    assert set(summary["dispensed_ml"]) == set(totals)
    for reagent, ml in totals.items():
        assert summary["dispensed_ml"][reagent] == pytest.approx(ml, abs=0.01)
    with open(folder / "data" / "titration.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    readings = [i for i, e in enumerate(events) if e["event"] == "measurement" and e.get("kind") == "ph"
                and "total_dispensed_ml" in e]
    assert float(rows[0]["total_dispensed_ml"]) == 0.0  # the 0 mL row: the pH read before the first dose
    rows = rows[1:]
    assert len(rows) == len(readings)
    for row, i in zip(rows, readings):  # every row's total is the ledger's at that reading
        assert float(row["total_dispensed_ml"]) == pytest.approx(
            dispensed(events[:i + 1])[0].get("NaOH", 0.0), abs=0.01)
    world = json.loads((folder / "sim_state.json").read_text())
    estimated = {e.get("reagent") for e in events if e["event"] == "dispense_cancelled" and e.get("estimated")
                 and "valve could not be confirmed" in str(e.get("reason", ""))}
    unsure: dict[str, float] = {}  # an opening sent and never confirmed when the run died: it may have run
    assumed: dict[str, float] = {}  # such an opening of a dose marked done: counted, it may not have run
    for e in events:
        if e["event"] == "dispense_cancelled":
            unsure[e.get("reagent")] = unsure.get(e.get("reagent"), 0.0) + float(e.get("unconfirmed_ml", 0.0))
        if e["event"] == "interrupted_marked_done":
            assumed[e.get("reagent")] = assumed.get(e.get("reagent"), 0.0) + float(e.get("assumed_ml", 0.0))
    for reagent, reservoir in world["reservoirs"].items():
        journal = totals.get(reagent, 0.0)
        if reagent in estimated:  # the valve's closing was not confirmed: the journal's is an upper bound
            assert reservoir["delivered_ml"] <= journal + 0.01
        else:
            assert journal - assumed.get(reagent, 0.0) - 0.01 <= reservoir["delivered_ml"] \
                <= journal + unsure.get(reagent, 0.0) + 0.01, reagent
    return {"events": len(events), "totals": totals, "sessions": summary.get("journal")}


def soak_one(tmp_path, seed):
    kind = KINDS[seed % len(KINDS)]
    soak = Soak(tmp_path / f"run{seed}", seed)
    scenario(soak, kind)
    return check_invariants(soak)


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 5])
def test_soak_short(tmp_path, seed):
    soak_one(tmp_path, seed)


@pytest.mark.soak
@pytest.mark.parametrize("seed", range(6, 42))
def test_soak_long(tmp_path, seed):
    soak_one(tmp_path, seed)
