"""Where the shipped ``skills/``, ``devices/`` and ``trees/`` are found.

The three folders live at the top of the repository. A wheel carries a copy of them as package data
(``bt_lab/_shipped/<name>``, written by ``setup.py``'s ``build_py`` step; nothing is duplicated in the
repository). So:

- ``shipped_path(name)``: the checkout's folder in a source or editable checkout (the folder beside
  ``pyproject.toml`` above this package), else the wheel's package data;
- ``project_path(name)``: ``./<name>`` when the working directory has that folder (a project made by
  ``bt-lab init``, or the repository itself), else ``shipped_path(name)``. The defaults of ``--lab``
  (``devices/sim_lab.yaml``) and ``--skills`` (``skills/``) come from here.

This module imports only the standard library: every layer may use it.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["SHIPPED", "PACKAGE_DATA", "checkout_root", "shipped_path", "project_path"]

#: the folders a wheel carries as package data
SHIPPED = ("skills", "devices", "trees")

#: where a built package keeps them
PACKAGE_DATA = Path(__file__).resolve().parent / "_shipped"


def checkout_root() -> Path | None:
    """The repository this package runs from (source or editable checkout), or None (an installed wheel)."""
    root = Path(__file__).resolve().parents[1]
    if (root / "pyproject.toml").is_file() and all((root / name).is_dir() for name in SHIPPED):
        return root
    return None


def shipped_path(name: str) -> Path:
    """The shipped folder ``name`` (one of ``SHIPPED``): the checkout's, else the package data's."""
    if name not in SHIPPED:
        raise ValueError(f"unknown shipped folder {name!r}; known: {', '.join(SHIPPED)}")
    root = checkout_root()
    if root is not None:
        return root / name
    return PACKAGE_DATA / name


def project_path(name: str, cwd: str | os.PathLike | None = None) -> Path:
    """``<cwd>/<name>`` when that folder exists (a project's own copy), else ``shipped_path(name)``."""
    here = Path(cwd if cwd is not None else os.getcwd()) / name
    if here.is_dir():
        return here
    return shipped_path(name)
