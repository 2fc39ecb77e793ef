"""Planner benchmark: a seeded set of constant-screw moves around the Panda's ready pose.

Prints the median plan time, the RMRC steps per plan, the deviations from the screw curve, and the plan
time as a multiple of one bare pinocchio forwardKinematics + computeFrameJacobian call measured in this
process. Run: python benchmarks/planner.py [--moves N] [--seed S]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pinocchio as pin

from bt_lab.geometry import position_distance, rotation_about, rotation_distance, transform
from bt_lab.robot import Panda, plan_screw_motion


def bare_call_seconds(robot: Panda, repeats: int = 20000) -> float:
    model, data, q, fid = robot.model, robot.data, robot.q_ready.copy(), robot.tcp_id
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(repeats):
            pin.forwardKinematics(model, data, q)
            pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL)
        best = min(best, (time.perf_counter() - t0) / repeats)
    return best


def moves(robot: Panda, n: int, seed: int, max_m: float = 0.12, max_deg: float = 45.0):
    rng = np.random.default_rng(seed)
    G0 = robot.fk(robot.q_ready)
    out = []
    for _ in range(n):
        d = rng.normal(size=3)
        d *= rng.uniform(0.0, max_m) / np.linalg.norm(d)
        axis = rng.normal(size=3)
        R = rotation_about(axis, np.deg2rad(rng.uniform(0.0, max_deg)))
        out.append(transform(R @ G0[:3, :3], G0[:3, 3] + d))
    return out


def time_plan(robot, q, G, repeats=5):
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        plan = plan_screw_motion(robot, q, G)
        best = min(best, time.perf_counter() - t0)
    return plan, best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--moves", type=int, default=50)
    ap.add_argument("--seed", type=int, default=2026)
    args = ap.parse_args(argv)

    robot = Panda()
    call = bare_call_seconds(robot)
    plans, times = [], []
    for G in moves(robot, args.moves, args.seed):
        plan, t = time_plan(robot, robot.q_ready, G)
        plans.append((plan, G))
        times.append(t)
    ok = [p for p, _ in plans if p.success]
    steps = np.array([p.iterations for p, _ in plans])
    dev_m = np.array([p.max_deviation_m for p in ok])
    dev_c = np.array([p.max_deviation_chord for p in ok])
    goal_m = np.array([position_distance(robot.fk(p.q_end), G) for p, G in plans if p.success])
    goal_c = np.array([rotation_distance(robot.fk(p.q_end), G) for p, G in plans if p.success])
    med = float(np.median(times))

    # The reference C++ figure: a 0.22 m move with a 60 deg turn.
    G0 = robot.fk(robot.q_ready)
    direction = np.array([1.0, 1.0, -1.0]) / np.sqrt(3)
    G_ref = transform(rotation_about([1, 0, 1], np.deg2rad(60)) @ G0[:3, :3], G0[:3, 3] + 0.22 * direction)
    ref_plan, ref_t = time_plan(robot, robot.q_ready, G_ref)

    print(f"bt-lab planner benchmark: {args.moves} moves around the ready pose (<= 12 cm, <= 45 deg), seed {args.seed}")
    print(f"  bare pinocchio forwardKinematics + computeFrameJacobian: {call * 1e6:.2f} us per call")
    print(f"  successes:              {len(ok)}/{len(plans)}")
    print(f"  plan time:              median {med * 1e3:.3f} ms, p90 {np.percentile(times, 90) * 1e3:.3f} ms, "
          f"max {max(times) * 1e3:.3f} ms")
    print(f"  plan time in bare calls: median {med / call:.0f}x (aim: <= 300x)")
    print(f"  RMRC steps per plan:    median {np.median(steps):.0f}, min {steps.min()}, max {steps.max()}")
    print(f"  deviation from screw:   max {dev_m.max() * 1e3:.3f} mm, median {np.median(dev_m) * 1e3:.3f} mm; "
          f"chord max {dev_c.max():.2e}, median {np.median(dev_c):.2e}")
    print(f"  error at the goal:      max {goal_m.max() * 1e3:.4f} mm, chord max {goal_c.max():.2e}")
    print(f"  reference move (0.22 m, 60 deg): success={ref_plan.success}, {ref_plan.iterations} steps, "
          f"{ref_t * 1e3:.3f} ms = {ref_t / call:.0f}x bare calls, deviation {ref_plan.max_deviation_m * 1e3:.3f} mm "
          f"(reference C++: 70 steps, 0.43 ms)")
    return 0 if len(ok) == len(plans) else 1


if __name__ == "__main__":
    raise SystemExit(main())
