"""Learning skills from one demonstration: filtering, constant-screw segmentation, guiding poses, transfer."""

from .demonstration import (
    Demonstration,
    DemonstrationError,
    gripper_events_from_width,
    load_demonstration,
    object_pose,
    read_pose_csv,
    save_demonstration,
    write_pose_csv,
)
from .library import SkillLibrary, default_skills_path
from .segmentation import filter_poses, segment, segment_property
from .skill import DEFAULT_SETTINGS, Skill, SkillError

__all__ = [
    "DEFAULT_SETTINGS",
    "Demonstration",
    "DemonstrationError",
    "Skill",
    "SkillError",
    "SkillLibrary",
    "filter_poses",
    "gripper_events_from_width",
    "load_demonstration",
    "object_pose",
    "read_pose_csv",
    "save_demonstration",
    "default_skills_path",
    "segment",
    "segment_property",
    "write_pose_csv",
]
