"""The files of a skill folder (``skills/<name>/``). Standard library only, so that listing a library's skill
names (``bt-lab validate``) imports neither numpy's geometry nor pinocchio."""

META = "demonstration.yaml"
"""The demonstration's description (objects, poses, gripper)."""
JOINTS = "demonstration.csv"
"""The demonstration as joint angles (time_s, q1..q7, gripper)."""
POSES = "poses.csv"
"""The demonstration as end-effector poses."""
SKILL_FILE = "skill.json"
"""The learned skill."""

__all__ = ["META", "JOINTS", "POSES", "SKILL_FILE"]
