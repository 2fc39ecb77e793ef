"""Collision-check benchmark: the geometry pre-flight of the three shipped trees on a lab.

For each tree: the motions, the time to plan them (ScLERP + RMRC, ``preflight(..., geometry=False)``), the
time to check them all for collisions (``bt_lab.run.geometry.check_geometry``: the forward walk, densified
samples, broad phase and exact distances; best of ``--repeats``, the collision model built once before),
the samples checked, the pairs computed exactly, and the smallest clearance over the tree.
Run: python benchmarks/collision.py [--lab devices/sim_lab.yaml] [--repeats 3]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from bt_lab.robot import Panda
from bt_lab.robot.collision import CollisionChecker
from bt_lab.run.geometry import check_geometry
from bt_lab.run.preflight import preflight
from bt_lab.run.session import RunOptions, prepare

ROOT = Path(__file__).resolve().parents[1]
TREES = ("pick_pour_place", "gold_nanoparticles", "magnetite")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lab", default=str(ROOT / "devices" / "sim_lab.yaml"))
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    panda = Panda()
    checker = CollisionChecker(panda)
    build_s = time.perf_counter() - t0
    print(f"lab {args.lab}")
    print(f"collision model (Panda meshes to convex hulls, SRDF pairs): {build_s * 1e3:.0f} ms, "
          f"{len(checker.arm.bodies)} arm bodies, {len(checker.arm.self_pairs)} self pairs")
    print(f"{'tree':<20} {'motions':>7} {'plan s':>8} {'check s':>8} {'check/plan':>10} {'samples':>8} "
          f"{'exact':>7} {'us/sample':>9}  smallest clearance")
    for tree in TREES:
        lab, skills, protocol = prepare(RunOptions(protocol=str(ROOT / "trees" / f"{tree}.yaml"), lab=args.lab,
                                                   skills=None))
        t0 = time.perf_counter()
        checks = preflight(protocol, lab, skills, panda, panda.q_ready, geometry=False)
        plan_s = time.perf_counter() - t0
        best = float("inf")
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            results = check_geometry(checks, lab, panda, checker)
            best = min(best, time.perf_counter() - t0)
        samples = sum(r.geometry.samples for r in results if r.geometry is not None)
        exact = sum(r.geometry.exact_pairs for r in results if r.geometry is not None)
        clearances = [(r.geometry.clearance, c.name) for r, c in zip(results, checks)
                      if r.geometry is not None and r.geometry.clearance is not None]
        low, leaf = min(clearances, key=lambda x: x[0].distance_m)
        collisions = sum(1 for r in results if not r.ok)
        print(f"{tree:<20} {len(checks):>7} {plan_s:>8.2f} {best:>8.2f} {best / plan_s:>10.2f} {samples:>8} "
              f"{exact:>7} {best / max(samples, 1) * 1e6:>9.1f}  {low.distance_m * 1e3:.1f} mm "
              f"({low.body_a} - {low.body_b}, {leaf})" + (f"; {collisions} COLLIDING" if collisions else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
