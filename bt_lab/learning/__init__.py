"""Learning skills from one demonstration: filtering, constant-screw segmentation, guiding poses, transfer.

The names below are imported on first use (PEP 562): ``from bt_lab.learning.library import SkillLibrary``
lists a library's skills without importing numpy's geometry or pinocchio (``bt-lab validate``).
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "Demonstration": "demonstration",
    "DemonstrationError": "demonstration",
    "gripper_events_from_width": "demonstration",
    "load_demonstration": "demonstration",
    "object_pose": "demonstration",
    "read_pose_csv": "demonstration",
    "save_demonstration": "demonstration",
    "write_pose_csv": "demonstration",
    "SkillLibrary": "library",
    "default_skills_path": "library",
    "filter_poses": "segmentation",
    "segment": "segmentation",
    "segment_property": "segmentation",
    "DEFAULT_SETTINGS": "skill",
    "Skill": "skill",
    "SkillError": "skill",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))
