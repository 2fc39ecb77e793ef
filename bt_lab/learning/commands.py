"""The text of ``bt-lab skills learn FOLDER`` and ``bt-lab skills list`` (the CLI only wires these up).

Both return a process exit status: 0 on success, 2 for bad input (a message on stderr, no traceback).
"""

from __future__ import annotations

import sys
from pathlib import Path

from .demonstration import JOINTS, META, POSES, DemonstrationError
from .library import SkillLibrary
from .skill import SKILL_FILE, Skill, SkillError, demonstration_digest

__all__ = ["skills_learn", "skills_list"]


def _guiding_summary(skill: Skill) -> str:
    return ", ".join(f"{name}: {len(skill.guiding_poses[name])}" for name in skill.object_order)


def _stored_digest(path: Path):
    try:
        return Skill.load(path).source.get("sha256")
    except SkillError:
        return None


def skills_learn(folder, out=None, err=None) -> int:
    """Learn (or re-learn) the skill in ``folder`` from its demonstration and write ``FOLDER/skill.json``.

    Prints one line: the skill, its segment count and guiding poses per object, and the file written."""
    out = out or sys.stdout
    err = err or sys.stderr
    folder = Path(folder)
    if not folder.is_dir():
        print(f"bt-lab skills learn: {folder}: no such folder (a skill folder holds {META} and "
              f"{JOINTS} or {POSES}; see docs/skills.md)", file=err)
        return 2
    try:
        skill = Skill.from_demonstration(folder)
        path = skill.save(folder / SKILL_FILE)
    except (DemonstrationError, SkillError) as exc:
        print(f"bt-lab skills learn: {exc}", file=err)
        return 2
    except (OSError, ValueError, KeyError, TypeError) as exc:
        print(f"bt-lab skills learn: {folder}: cannot learn from this demonstration: {exc}", file=err)
        return 2
    print(f"learned {skill.name} from {skill.n_poses} poses: {skill.segments} segments, guiding poses "
          f"{_guiding_summary(skill)} -> {path}", file=out)
    return 0


def skills_list(library_path="skills", out=None, err=None) -> int:
    """Print each skill of the library as an aligned table: name, objects (visiting order), segments,
    guiding poses per object, and whether ``skill.json`` is current. Returns 2 when the library is missing
    or a skill cannot be read (its row says why)."""
    out = out or sys.stdout
    err = err or sys.stderr
    root = Path(library_path)
    if not root.is_dir():
        print(f"bt-lab skills list: {root}: no such skill library folder", file=err)
        return 2
    library = SkillLibrary(root)
    names = library.names()
    if not names:
        print(f"bt-lab skills list: {root}: no skills (each skill is a folder with {META})", file=err)
        return 2
    rows = [("skill", "objects", "segments", "guiding poses", "skill.json")]
    status = 0
    problems = []
    for name in names:
        folder = root / name
        try:
            skill = library[name]
        except (DemonstrationError, SkillError, OSError, ValueError, KeyError) as exc:
            rows.append((name, "-", "-", "-", "unreadable"))
            problems.append(f"{name}: {exc}")
            status = 2
            continue
        learned = folder / SKILL_FILE
        if not learned.is_file():
            state = "not learned"
        elif (folder / META).is_file() and _stored_digest(learned) != demonstration_digest(folder):
            state = "stale (learned afresh in memory)"
        else:
            state = "current"
        rows.append((name, ", ".join(skill.object_order), str(skill.segments), _guiding_summary(skill), state))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for r in rows:
        print("  ".join(c.rjust(w) if i == 2 else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths))).rstrip(),
              file=out)
    for p in problems:
        print(f"bt-lab skills list: {p}", file=err)
    return status
