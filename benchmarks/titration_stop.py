"""Stopping a titration at pH 10 on the simulated lab: `titrate` (trees/magnetite_ph10.yaml) against
today's fixed-dose loop (trees/magnetite.yaml with `ph_at_least: 10` for 12). Prints the final pH, the
doses and the NaOH used of each; then the dose rule alone (``next_dose_ml``) on the simulated lab's
titration model with the pH probe's noise (0.02 pH, 0.01 resolution), over many noise seeds, for a few
targets: how often it ends within +- 0.2, and in how many doses.
Usage: python benchmarks/titration_stop.py [--seeds N]"""

import argparse
import io
import sys
import tempfile
from pathlib import Path

from bt_lab.cli import main
from bt_lab.run.journal import read_journal

ROOT = Path(__file__).resolve().parents[1]


def run(tree: Path, folder: Path) -> None:
    assert main(["run", str(tree), "--out", str(folder), "--quiet"], ) == 0
    events = read_journal(folder)
    ph = [e["value"] for e in events if e["event"] == "measurement" and e["kind"] == "ph"]
    doses = [e["volume_ml"] for e in events if e["event"] == "action_finished" and e.get("reagent") == "NaOH"]
    print(f"{tree.name:28s} final pH {ph[-1]:6.2f}  {len(doses):3d} doses  {sum(doses):7.2f} mL NaOH  "
          f"last doses {', '.join(f'{d:.2f}' for d in doses[-4:])} mL")


def rule_on_model(target: float, seeds: int, noise_sd: float = 0.02) -> str:
    import numpy as np

    from bt_lab.sim.chemistry import TitrationModel
    from bt_lab.tree.titrate import Titration

    model, ends, rounds = TitrationModel(), {"within": 0, "overshoot": 0, "used up": 0}, []
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        t = Titration("NaOH", target, 0.2, largest_ml=10.0, smallest_ml=0.1, total_ml=300.0)
        added = 0.0
        while True:
            t.read(added, round(float(model.ph(added) + rng.normal(0.0, noise_sd)), 2))
            if t.decide() is not None:
                break
            added += t.dose_ml
        ends[t.outcome] += 1
        rounds.append(len(t.readings) - 1)
    return (f"target pH {target:5.1f}: {ends['within']}/{seeds} within +- 0.2, {ends['overshoot']} overshoot, "
            f"{ends['used up']} used up; {np.mean(rounds):.1f} doses on average (most {max(rounds)})")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="titrate against fixed doses at pH 10")
    parser.add_argument("--seeds", type=int, default=200)
    seeds = parser.parse_args().seeds
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        fixed = tmp / "magnetite_fixed_ph10.yaml"
        fixed.write_text((ROOT / "trees" / "magnetite.yaml").read_text().replace("value: 12}", "value: 10}"))
        saved, sys.stdout = sys.stdout, io.StringIO()
        try:
            run(fixed, tmp / "fixed")
            line1 = sys.stdout.getvalue()
            sys.stdout = io.StringIO()
            run(ROOT / "trees" / "magnetite_ph10.yaml", tmp / "titrate")
            line2 = sys.stdout.getvalue()
        finally:
            sys.stdout = saved
        print(line1.strip().splitlines()[-1])
        print(line2.strip().splitlines()[-1])
    print(f"the dose rule on the titration model (largest 10 mL, smallest 0.1 mL, damping 0.15), {seeds} seeds:")
    for target in (8.0, 9.0, 9.5, 10.0, 10.5, 11.0, 11.5):
        print("  " + rule_on_model(target, seeds))
