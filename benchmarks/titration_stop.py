"""Stopping a titration at pH 10 on the simulated lab: `titrate` (trees/magnetite_ph10.yaml) against
today's fixed-dose loop (trees/magnetite.yaml with `ph_at_least: 10` for 12). Prints the final pH, the
doses and the NaOH used of each. Usage: python benchmarks/titration_stop.py"""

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


if __name__ == "__main__":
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
