"""Segmentation benchmark: the real scoop-and-pour demonstration (220 poses) and a dense 1 kHz recording.

The dense recording is the real one resampled 20x along its own screws (about 1 kHz if the original ran
near 50 Hz) with 0.3 mm of position noise. Prints segment counts and best-of-N times.
Run: python benchmarks/segmentation.py
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from bt_lab.geometry import sclerp
from bt_lab.learning import filter_poses, read_pose_csv, segment

DATA = Path(__file__).resolve().parent.parent / "tests" / "data" / "scoop_and_pour" / "ee_trajectory.csv"


def best_of(fn, repeats):
    best, out = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> int:
    poses = read_pose_csv(DATA)
    rng = np.random.default_rng(0)
    taus = np.linspace(0, 1, 20, endpoint=False)
    dense = np.concatenate([sclerp(poses[i], poses[i + 1], taus) for i in range(len(poses) - 1)] + [poses[-1:]])
    dense[:, :3, 3] += rng.normal(scale=0.0003, size=(len(dense), 3))

    print("bt-lab segmentation benchmark (eps_p = 0.01 m, eps_phi = 0.15)")
    t, ends = best_of(lambda: segment(poses), 20)
    print(f"  real demonstration, {len(poses)} poses: {len(ends)} segments in {t * 1e3:.1f} ms "
          f"(reference C++: 18 segments in ~26 ms)")
    t, ends = best_of(lambda: segment(poses, 0.015, 0.15), 20)
    print(f"  real demonstration, eps_p = 0.015:     {len(ends)} segments in {t * 1e3:.1f} ms "
          f"(reference C++: 17)")
    t_f, kept = best_of(lambda: filter_poses(dense), 5)
    t_s, ends = best_of(lambda: segment(dense[kept]), 5)
    print(f"  dense 1 kHz recording, {len(dense)} poses: filter {t_f * 1e3:.1f} ms -> {len(kept)} poses, "
          f"segment {t_s * 1e3:.1f} ms -> {len(ends)} segments (reference C++: 1076 segments)")
    t, ends = best_of(lambda: segment(dense), 3)
    print(f"  dense 1 kHz recording, unfiltered:     {len(ends)} segments in {t * 1e3:.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
