"""The skill library: ``skills/<name>/`` folders, each a demonstration and its learned ``skill.json``."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from .layout import JOINTS, META, POSES, SKILL_FILE

if TYPE_CHECKING:
    from .skill import Skill

__all__ = ["SkillLibrary", "default_skills_path"]


def default_skills_path() -> Path:
    """``./skills`` when the working directory has one, else the shipped ``skills/`` folder (the checkout's,
    or the installed package's)."""
    from bt_lab.shipped import project_path

    return project_path("skills")


class SkillLibrary:
    """Maps skill names (folder names) to ``Skill``s.

    ``library[name]`` loads ``skill.json`` when it matches the demonstration beside it, and otherwise
    learns the skill from the demonstration (in memory; ``bt-lab skills learn`` writes the file).
    ``name in library`` tells whether such a folder exists.
    """

    def __init__(self, path=None):
        self.path = Path(path) if path is not None else default_skills_path()
        self._cache: dict[str, Skill] = {}

    def names(self) -> list[str]:
        if not self.path.is_dir():
            return []
        return sorted(p.name for p in self.path.iterdir() if self._is_skill_folder(p))

    @staticmethod
    def _is_skill_folder(p: Path) -> bool:
        return p.is_dir() and any((p / f).is_file() for f in (META, SKILL_FILE))

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and self._is_skill_folder(self.path / name)

    def __iter__(self):
        return iter(self.names())

    def __len__(self) -> int:
        return len(self.names())

    def __getitem__(self, name: str) -> Skill:
        if name in self._cache:
            return self._cache[name]
        from .skill import Skill, SkillError, demonstration_digest  # numpy and pinocchio: only to load one

        if name not in self:
            known = ", ".join(self.names()) or "none"
            raise KeyError(f"no skill {name!r} in {self.path} (skills: {known})")
        folder = self.path / name
        skill = None
        has_demo = (folder / META).is_file() and ((folder / JOINTS).is_file() or (folder / POSES).is_file())
        if (folder / SKILL_FILE).is_file():
            skill = Skill.load(folder)
            if has_demo and skill.source.get("sha256") != demonstration_digest(folder):
                skill = None  # stale: the demonstration changed since the skill was learned
        if skill is None:
            if not has_demo:
                raise SkillError(f"{folder}: neither a current {SKILL_FILE} nor a demonstration to learn from")
            skill = Skill.from_demonstration(folder)
        skill.name = name
        self._cache[name] = skill
        return skill
