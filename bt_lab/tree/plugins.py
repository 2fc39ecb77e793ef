"""User node types: Python modules that register ``NodeType`` records (``registry.register``).

Two ways in, both read before a protocol's tree is checked:

- an installed distribution declares an entry point in the group ``bt_lab.nodes``; the object it names is
  loaded (importing its module registers the types; a ``NodeType``, or a list of them, that is not yet
  registered is registered);
- a protocol file lists modules under ``plugins:``; each is imported with the protocol's own folder first
  on ``sys.path``. A module that is not found, fails to import or registers a type whose name is taken is
  a located problem of the file (``path:line:col``, exit 2).

Importing a module twice is a no-op (Python caches modules), so a protocol read again (``validate`` then
``run``, or a resume) registers nothing twice.
"""

from __future__ import annotations

import importlib
import os
import sys
from importlib import metadata

from . import registry

__all__ = ["ENTRY_POINT_GROUP", "load_entry_points", "entry_point_failures", "import_plugin"]

ENTRY_POINT_GROUP = "bt_lab.nodes"
_loaded_entry_points: dict[str, str | None] = {}  # entry point name -> None or why it failed


def _register_exported(obj) -> None:
    items = obj if isinstance(obj, (list, tuple)) else [obj]
    for item in items:
        if isinstance(item, registry.NodeType) and registry.REGISTRY.get(item.name) is not item:
            registry.register(item)


def load_entry_points() -> dict[str, str | None]:
    """Load every ``bt_lab.nodes`` entry point once per process; returns each one's failure (None: ok)."""
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        key = f"'{ep.name} = {ep.value}'{_installed_by(ep)}"
        if key in _loaded_entry_points:
            continue
        try:
            _register_exported(ep.load())
            _loaded_entry_points[key] = None
        except Exception as exc:  # noqa: BLE001 - reported by the loader, located at the protocol
            _loaded_entry_points[key] = f"{type(exc).__name__}: {exc}"
    return dict(_loaded_entry_points)


def _installed_by(ep: metadata.EntryPoint) -> str:
    """`` of DIST VERSION``: which installed distribution declares the entry point (what to fix or uninstall)."""
    dist = getattr(ep, "dist", None)
    if dist is None:
        return ""
    name = dist.metadata["Name"] or getattr(dist, "name", None)
    return f" of {name} {dist.version}" if name else ""


def entry_point_failures() -> list[str]:
    """Each ``bt_lab.nodes`` entry point that could not be loaded, as a sentence (loading them if not yet)."""
    return [f"the node types of entry point {key} ({ENTRY_POINT_GROUP}) could not be loaded: {failure}"
            for key, failure in load_entry_points().items() if failure is not None]


def import_plugin(name: str, folder: str) -> str | None:
    """Import the plugin module ``name`` (``folder`` first on the path); returns why it failed, or None."""
    if name.endswith(".py") or "/" in name or os.sep in name:
        return _file_named(name, folder)
    if not all(part.isidentifier() for part in name.split(".")):
        return f"plugin '{name}' is not a Python module name (such as my_nodes or lab.nodes)"
    top = name.split(".", 1)[0]
    beside = _beside(top, folder)
    if top in sys.stdlib_module_names and beside is not None:
        return (f"plugin module '{name}' has the name of a module of Python's standard library, which bt-lab "
                f"and its libraries import: {beside} is not read: give it a name of its own")
    if beside is not None and top in sys.modules and not _within(sys.modules[top], folder):
        return _shadowed(name, sys.modules[top], beside)
    added = folder not in sys.path
    if added:
        sys.path.insert(0, folder)
    before = (set(registry.REGISTRY), set(registry.ALIASES))
    try:
        importlib.import_module(name)
    except Exception as exc:  # noqa: BLE001 - the user's module: whatever it raised, located
        _unregister_since(*before)  # a module that failed leaves no half of its types behind
        if isinstance(exc, ModuleNotFoundError) and exc.name and (name == exc.name or
                                                                  name.startswith(exc.name + ".")):
            return (f"plugin module '{name}' not found (looked in {folder} and on the Python path)")
        if isinstance(exc, ImportError):
            return f"plugin module '{name}' could not be imported: {type(exc).__name__}: {exc}"
        if isinstance(exc, ValueError):  # registry.register: a clash, an unknown kind or parameter type
            return f"plugin module '{name}': {exc}"
        return f"plugin module '{name}' failed to import: {type(exc).__name__}: {exc}"
    finally:
        if added and os.path.abspath(folder) in (os.path.abspath(p) for p in sys.path[:1]):
            sys.path.pop(0)
    return None


def _unregister_since(types: set[str], aliases: set[str]) -> None:
    """Take back the node types (and aliases) registered since ``types``/``aliases`` were the registry's."""
    for name in set(registry.REGISTRY) - types:
        del registry.REGISTRY[name]
    for alias in set(registry.ALIASES) - aliases:
        del registry.ALIASES[alias]


def _beside(top: str, folder: str) -> str | None:
    """The module ``top`` as a file or package in ``folder``, if there is one."""
    for candidate in (os.path.join(folder, top + ".py"), os.path.join(folder, top)):
        if os.path.isfile(candidate) or os.path.isdir(candidate):
            return candidate
    return None


def _within(module, folder: str) -> bool:
    where = getattr(module, "__file__", None) or next(iter(getattr(module, "__path__", []) or []), None)
    if where is None:
        return False
    real = os.path.realpath(folder).rstrip(os.sep) + os.sep
    return os.path.realpath(where).startswith(real)


def _shadowed(name: str, module, beside: str) -> str:
    where = getattr(module, "__file__", None) or "a built-in module"
    return (f"plugin module '{name}' is another module already imported (from {where}); {beside} is not "
            "read: give it a name of its own")


def _file_named(name: str, folder: str) -> str:
    """A plugins entry written as a file (``pulse_nodes.py``, ``./nodes/pulse.py``): what to write instead."""
    path = os.path.normpath(os.path.join(folder, name))
    stem = path[:-3] if path.endswith(".py") else path
    rel = os.path.relpath(stem, folder)
    module = rel.replace(os.sep, ".") if not rel.startswith(os.pardir) else os.path.basename(stem)
    if not all(part.isidentifier() for part in module.split(".")):
        module = "a name such as my_nodes"
    else:
        module = f"'{module}'"
    return (f"plugin '{name}' is a file name; plugins names a Python module: write {module} (a module beside "
            "the protocol is found; one elsewhere must be on the Python path)")
