"""The paper's validation of the user-guided planner: pick -> pour -> place for random task instances.

For each of ``--trials`` seeded task instances the beaker (pick), the flask (pour) and the beaker's place
pose (place) are each moved by up to +-5 cm horizontally and turned by up to +-20 deg about the vertical
from where they stood in the demonstration scene (devices/demo_scene.yaml). The three learned skills of
the library are planned one after another with ``Skill.plan``, each from where the previous one ended, the
first from the Panda's ready pose. Prints per trial whether all three planned, the pour's largest deviation
from its constant screws (mm and quaternion chord), and how far the beaker's lip wandered while the planned
motion tilted the beaker (the tilt turns about the lip, so it should stay put), then ``k/10 successes``.
The paper got 10/10 on the real robot.

``--skills`` also plans every skill of the library from the ready pose for its demonstration scene and for
``--moved`` randomly moved instances, and prints its segments and guiding poses.

Run: python benchmarks/validation.py [--trials 10] [--seed 0] [--skills] [--library skills]
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from bt_lab.geometry import rotation_about
from bt_lab.learning import SkillLibrary
from bt_lab.learning.synthetic import SKILLS, design, load_demo_scene
from bt_lab.robot import Panda


def moved(G: np.ndarray, rng, max_shift_m: float = 0.05, max_turn_deg: float = 20.0) -> np.ndarray:
    """``G`` shifted horizontally by up to ``max_shift_m`` per axis and turned about the vertical through
    its origin by up to ``max_turn_deg``."""
    out = np.array(G, dtype=float)
    out[:2, 3] += rng.uniform(-max_shift_m, max_shift_m, size=2)
    out[:3, :3] = rotation_about(np.array([0.0, 0.0, 1.0]), math.radians(rng.uniform(-max_turn_deg, max_turn_deg))) \
        @ out[:3, :3]
    return out


def lip_drift_m(robot, plan, lip_in_tool, first_row: int, last_row: int) -> tuple[float, float]:
    """Largest distance (m) of the beaker's lip from where it started over plan rows ``first..last``, and
    the same for the tool point (for scale)."""
    poses = np.array([robot.fk(q) for q in plan.joint_path[first_row:last_row + 1]])
    lips = poses[:, :3, :3] @ lip_in_tool + poses[:, :3, 3]
    tool = poses[:, :3, 3]
    return (float(np.linalg.norm(lips - lips[0], axis=1).max()),
            float(np.linalg.norm(tool - tool[0], axis=1).max()))


def tilt_rows(skill, plan):
    """Rows of the planned pour where the largest turn between consecutive guiding poses happens (the tilt)."""
    visits = skill.visits()
    angles = []
    for j in range(1, len(visits)):
        R = visits[j - 1][1][:3, :3].T @ visits[j][1][:3, :3]
        angles.append(math.acos(max(-1.0, min(1.0, 0.5 * (np.trace(R) - 1.0)))))
    j = int(np.argmax(angles)) + 1  # motion j of the plan ends at guiding pose j (motion 0: the approach)
    ends = [0] + plan.segment_ends
    return ends[j], ends[j + 1], math.degrees(angles[j - 1])


def validation(library: SkillLibrary, robot: Panda, trials: int, seed: int, out=print) -> int:
    scene = load_demo_scene()
    pick, pour, place = library["pick"], library["pour"], library["place"]
    lip_in_tool = design("pour", scene, robot).features["lip_in_tool"]
    beaker, flask = scene.objects["beaker"], scene.objects["flask"]
    rng = np.random.default_rng(seed)
    successes = 0
    out(f"{'trial':>5}  {'pick':>4}  {'pour':>4}  {'place':>5}  {'pour dev mm':>11}  {'pour dev chord':>14}  "
        f"{'tilt deg':>8}  {'lip drift mm':>12}  {'tool swing mm':>13}")
    for trial in range(1, trials + 1):
        beaker_at, flask_at, place_at = moved(beaker, rng), moved(flask, rng), moved(beaker, rng)
        q = robot.q_ready.copy()
        p1 = pick.plan(robot, q, {"vial": beaker_at})
        p2 = pour.plan(robot, p1.q_end, {"flask": flask_at}) if p1.success else None
        p3 = place.plan(robot, p2.q_end, {"vial_stand": place_at}) if p2 is not None and p2.success else None
        ok = bool(p1.success and p2 is not None and p2.success and p3 is not None and p3.success)
        successes += ok
        mark = lambda p: "-" if p is None else ("ok" if p.success else "FAIL")  # noqa: E731
        if p2 is not None and p2.success:
            a, b, tilt = tilt_rows(pour, p2)
            drift, swing = lip_drift_m(robot, p2, lip_in_tool, a, b)
            figures = (f"{p2.max_deviation_m * 1000:11.3f}  {p2.max_deviation_chord:14.5f}  {tilt:8.1f}  "
                       f"{drift * 1000:12.2f}  {swing * 1000:13.1f}")
        else:
            figures = f"{'-':>11}  {'-':>14}  {'-':>8}  {'-':>12}  {'-':>13}"
        out(f"{trial:5d}  {mark(p1):>4}  {mark(p2):>4}  {mark(p3):>5}  {figures}")
        for p in (p1, p2, p3):
            if p is not None and not p.success:
                out(f"       {p.message}")
    out(f"{successes}/{trials} successes")
    return successes


def skills_report(library: SkillLibrary, robot: Panda, moved_count: int, seed: int, out=print) -> int:
    """Plan every skill from the ready pose for its demonstration scene and ``moved_count`` moved instances."""
    scene = load_demo_scene()
    rng = np.random.default_rng(seed + 1)
    failures = 0
    out(f"{'skill':<18} {'objects':<12} {'segments':>8}  {'guiding poses':<16} {'demo scene':>10}  moved")
    for name in SKILLS:
        if name not in library:
            out(f"{name:<18} (missing from the library)")
            failures += 1
            continue
        skill = library[name]
        objects = scene.skill_objects(name)
        results = []
        for k in range(moved_count + 1):
            inst = objects if k == 0 else {o: moved(G, rng) for o, G in objects.items()}
            plan = skill.plan(robot, robot.q_ready, inst)
            results.append(plan.success)
            if not plan.success:
                failures += 1
                out(f"    {name} instance {k}: {plan.message}")
        gp = ", ".join(f"{o}: {len(v)}" for o, v in skill.guiding_poses.items())
        out(f"{name:<18} {', '.join(skill.object_order):<12} {skill.segments:>8}  {gp:<16} "
            f"{'ok' if results[0] else 'FAIL':>10}  {sum(results[1:])}/{moved_count}")
    return failures


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--library", default="skills")
    parser.add_argument("--skills", action="store_true", help="also plan every skill for moved instances")
    parser.add_argument("--moved", type=int, default=10, help="moved instances per skill with --skills")
    args = parser.parse_args(argv)
    robot = Panda()
    library = SkillLibrary(args.library)
    if args.skills:
        skills_report(library, robot, args.moved, args.seed)
        print()
    k = validation(library, robot, args.trials, args.seed)
    return 0 if k == args.trials else 1


if __name__ == "__main__":
    sys.exit(main())
