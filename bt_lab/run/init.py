"""``bt-lab init DIR``: a starter project to edit, made from the shipped files.

DIR gets the simulated lab (``devices/sim_lab.yaml``), the skill library (``skills/``), the shipped
protocols (``trees/``) and a short ``README.md``. Inside DIR, ``bt-lab run trees/magnetite.yaml`` uses
them: the default lab and skill library are the working directory's own when it has them
(``bt_lab.shipped.project_path``). A DIR that holds anything is refused unless ``force`` (then the
starter files are written over, and nothing else in DIR is touched).
"""

from __future__ import annotations

import shutil
from pathlib import Path

from bt_lab.shipped import shipped_path

__all__ = ["InitError", "STARTER_LAB", "init_project"]

#: the lab file of a starter project, relative to its folder
STARTER_LAB = Path("devices") / "sim_lab.yaml"

README = """\
# {name}: a bt-lab project

Made by `bt-lab init`. Everything here is yours to edit:

- `devices/sim_lab.yaml`: the simulated bench (object poses, dispensers, relays, probes, camera);
  copy it to describe your real bench (`docs/lab-file.md` in the bt-lab repository).
- `skills/`: the skill library, one folder per skill (a demonstration and its learned `skill.json`).
- `trees/`: the protocols: `magnetite.yaml`, `magnetite_ph10.yaml` (stopped at pH 10 with `titrate`),
  `gold_nanoparticles.yaml` and `pick_pour_place.yaml`.

From this folder:

```sh
bt-lab validate trees/*.yaml            # every problem as path:line:col
bt-lab run trees/magnetite.yaml         # on the simulated lab; the run folder goes under runs/
bt-lab report runs/<folder>             # (re)write a run's report.html
```

The commands use `./devices/sim_lab.yaml` and `./skills/` by default (`--lab`, `--skills` to change).
"""


class InitError(ValueError):
    """DIR cannot take a starter project; ``str()`` says why."""


def _skip(folder, names):
    return [n for n in names if n == "__pycache__" or n.endswith(".pyc") or n.startswith(".")]


def init_project(folder, force: bool = False) -> list[Path]:
    """Write a starter project into ``folder`` (made when missing); the paths written, relative to it.

    Raises ``InitError`` when ``folder`` is a file, or holds anything and ``force`` is false."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise InitError(f"{folder}: not a directory")
    if folder.is_dir() and any(folder.iterdir()) and not force:
        raise InitError(f"{folder}: not empty (use --force to write the starter files over what is there)")
    devices, skills, trees = shipped_path("devices"), shipped_path("skills"), shipped_path("trees")
    starter_skills = sorted(p for p in skills.iterdir() if p.is_dir() and not p.name.startswith((".", "_")))
    starter_trees = sorted(trees.glob("*.yaml"))
    # (--force) whatever stands where a starter folder or file goes is named before anything is written
    folders = [STARTER_LAB.parent, Path("skills"), Path("trees")] + [Path("skills") / p.name for p in starter_skills]
    files = [STARTER_LAB, Path("README.md")] + [Path("trees") / p.name for p in starter_trees]
    for rel in folders:
        if (folder / rel).exists() and not (folder / rel).is_dir():
            raise InitError(f"{folder / rel}: not a folder, and the starter project puts one there (move it away)")
    for rel in files:
        if (folder / rel).is_dir():
            raise InitError(f"{folder / rel}: a folder, and the starter project writes a file there (move it away)")
    written: list[Path] = []
    (folder / STARTER_LAB.parent).mkdir(parents=True, exist_ok=True)
    shutil.copyfile(devices / STARTER_LAB.name, folder / STARTER_LAB)
    written.append(STARTER_LAB)
    for skill in starter_skills:
        shutil.copytree(skill, folder / "skills" / skill.name, ignore=_skip, dirs_exist_ok=True)
        written.append(Path("skills") / skill.name)
    (folder / "trees").mkdir(exist_ok=True)
    for tree in starter_trees:
        shutil.copyfile(tree, folder / "trees" / tree.name)
        written.append(Path("trees") / tree.name)
    (folder / "README.md").write_text(README.format(name=folder.resolve().name), encoding="utf-8")
    written.append(Path("README.md"))
    return written
