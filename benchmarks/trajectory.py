"""Trajectory benchmark: every motion of the three shipped trees, timed for both robot models.

Prints, per motion and model: the trajectory's duration, the worst velocity / acceleration / jerk fraction
of its 1 kHz samples (bt_lab.robot.limits.check, limits times the speed scale), the tool's largest
deviation from the planned rows' polyline, the time to plan the motion and the time from plan to
trajectory (ms, best of --repeats). Then the totals and medians.
Run: python benchmarks/trajectory.py [--speed-scale 0.3] [--repeats 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from bt_lab.robot import Panda
from bt_lab.robot.limits import check
from bt_lab.robot.timelaw import tool_deviation, trajectory
from bt_lab.run.preflight import skill_leaves_in_order
from bt_lab.run.session import RunOptions, prepare

TREES = ("trees/pick_pour_place.yaml", "trees/magnetite.yaml", "trees/gold_nanoparticles.yaml")


def motions(panda, repeats):
    out = []
    for tree in TREES:
        lab, skills, protocol = prepare(RunOptions(protocol=tree, lab=None, skills=None))
        q = panda.q_ready.copy()
        for spec in skill_leaves_in_order(protocol.root):
            skill = skills[spec.params.get("skill") or spec.type]
            task = {skill.object_order[0]: lab.objects[spec.params["object"]].pose}
            best, plan = float("inf"), None
            for _ in range(repeats):
                t0 = time.perf_counter()
                plan = skill.plan(panda, q, task)
                best = min(best, time.perf_counter() - t0)
            out.append((tree.split("/")[-1].removesuffix(".yaml"), spec.name, plan, best))
            if plan.success:
                q = plan.q_end
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--speed-scale", type=float, default=0.3)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    panda = Panda()
    items = motions(panda, args.repeats)
    print(f"{'model':5} {'tree':18} {'motion':34} {'dur s':>6} {'v':>5} {'a':>5} {'j':>5} {'dev mm':>6} "
          f"{'plan ms':>7} {'traj ms':>7}")
    for model in ("panda", "fr3"):
        rows = []
        for tree, name, plan, plan_s in items:
            best = float("inf")
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                traj = trajectory(plan, model=model, speed_scale=args.speed_scale, robot=panda)
                best = min(best, time.perf_counter() - t0)
            t, q = traj.sample(1000.0)
            r = check(t, q, model, args.speed_scale)
            dev = tool_deviation(q, plan.joint_path, panda)
            rows.append((traj.duration, r.velocity.max(), r.acceleration.max(), r.jerk.max(), dev, plan_s, best))
            print(f"{model:5} {tree:18} {name[:34]:34} {traj.duration:6.2f} {r.velocity.max():5.2f} "
                  f"{r.acceleration.max():5.2f} {r.jerk.max():5.2f} {dev * 1e3:6.3f} {plan_s * 1e3:7.2f} "
                  f"{best * 1e3:7.2f}")
        a = np.array(rows)
        print(f"{model}: {len(rows)} motions, total {a[:, 0].sum():.1f} s; worst fractions v {a[:, 1].max():.3f} "
              f"a {a[:, 2].max():.3f} j {a[:, 3].max():.3f}; tool deviation max {a[:, 4].max() * 1e3:.3f} mm; "
              f"plan median {np.median(a[:, 5]) * 1e3:.2f} ms, trajectory median {np.median(a[:, 6]) * 1e3:.2f} ms "
              f"(max {a[:, 6].max() * 1e3:.1f} ms)")


if __name__ == "__main__":
    main()
