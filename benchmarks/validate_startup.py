"""Start-up cost of ``bt-lab validate``: bare Python, then validate, each in a fresh process; prints the
median wall times and which heavy modules the validate process imported.

    python benchmarks/validate_startup.py [repeats] [--against CHECKOUT]

``--against /work/main`` runs the same in another checkout (its bt_lab, its trees): the before.

The aim (issue 12): validate under 0.2 s beyond ``python -c pass``, importing neither pinocchio, coal,
ruckig, OpenCV nor matplotlib (nor pint, for the units the shipped trees use).
"""

import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("pinocchio", "coal", "ruckig", "cv2", "matplotlib", "pint", "py_trees", "numpy")
VALIDATE = "from bt_lab.cli import main; main(['validate', *sys.argv[1:]])"
REPORT = ("import atexit, sys\n"
          "atexit.register(lambda: print('imported:', ' '.join(m for m in " + repr(HEAVY) + " if m in sys.modules), "
          "file=sys.stderr))\n")


ENV = None


def wall(args, repeats):
    """Median and best wall time, and the median CPU time (user + sys: steadier on a busy machine)."""
    times, cpu = [], []
    for _ in range(repeats):
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run(args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False, env=ENV)
        times.append(time.perf_counter() - t0)
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu.append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
    return statistics.median(times), min(times), statistics.median(cpu)


def main(repeats: int = 15) -> None:
    py = sys.executable
    cases = [
        ("python -c pass", [py, "-c", "pass"], None),
        ("bt-lab validate trees/magnetite.yaml", [py, "-c", "import sys; " + VALIDATE, "trees/magnetite.yaml"],
         ["trees/magnetite.yaml"]),
        ("bt-lab validate trees/*.yaml --lab devices/sim_lab.yaml",
         [py, "-c", "import sys; " + VALIDATE]
         + sorted(str(p.relative_to(ROOT)) for p in (ROOT / "trees").glob("*.yaml"))
         + ["--lab", "devices/sim_lab.yaml"], None),
    ]
    bare = None
    for name, args, _ in cases:
        median, best, cpu = wall(args, repeats)
        if bare is None:
            bare, bare_cpu = median, cpu
            print(f"{name:58s} median {1e3 * median:6.0f} ms  (best {1e3 * best:4.0f} ms, cpu {1e3 * cpu:4.0f} ms)")
            continue
        probe = subprocess.run([py, "-c", REPORT + "import sys; " + VALIDATE] + args[3:], cwd=ROOT,
                               capture_output=True, text=True, check=False, env=ENV)
        imported = [line for line in probe.stderr.splitlines() if line.startswith("imported:")]
        print(f"{name:58s} median {1e3 * median:6.0f} ms  (best {1e3 * best:4.0f} ms, cpu {1e3 * cpu:4.0f} ms), "
              f"{1e3 * (median - bare):+5.0f} ms beyond bare Python (cpu {1e3 * (cpu - bare_cpu):+5.0f} ms); "
              f"exit {probe.returncode}; "
              f"{imported[-1] if imported else 'imported: ?'}")


if __name__ == "__main__":
    argv = sys.argv[1:]
    if "--against" in argv:
        i = argv.index("--against")
        ROOT = Path(argv[i + 1]).resolve()
        print(f"in {ROOT}")
        del argv[i:i + 2]
    main(int(argv[0]) if argv else 15)
