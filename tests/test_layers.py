"""The layers of docs/architecture.md hold in the code: no upward import, no cycle between layers.

Every module under ``bt_lab/`` is parsed (``ast``, never imported) and each of its imports of ``bt_lab``
(at the top, inside functions, under ``TYPE_CHECKING``: all of them) is checked against the layer table
read from docs/architecture.md itself, so the document and the code cannot drift apart. The one
documented exception is ``run/events.py``, the journal's schema: lower layers may import it, and it
imports only the standard library (else it would close a cycle through the layers that import it).
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "bt_lab"
ARCHITECTURE = ROOT / "docs" / "architecture.md"
#: the module any layer may import (docs/architecture.md: "with one exception")
EXCEPTION = "bt_lab.run.events"


def layer_table(text: str) -> list[str]:
    """The layers in the order of the table under "## Layers": ``clock``, ``config``, ... (``.py`` dropped)."""
    section = text.split("## Layers", 1)[1].split("\n## ", 1)[0]
    layers = [m.group(1).removesuffix(".py") for m in re.finditer(r"^\| `([a-z_]+(?:\.py)?)` \|", section, re.M)]
    assert layers, "no layer table under '## Layers' in docs/architecture.md"
    return layers


def module_sources(package: Path = PACKAGE) -> dict[str, str]:
    """``{"bt_lab.run.session": source, ...}`` of every module of the package (``__init__`` as the package)."""
    out = {}
    for path in sorted(package.rglob("*.py")):
        parts = list(path.relative_to(package.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path.read_text(encoding="utf-8")
    return out


def imports_of(module: str, source: str, modules: set[str]) -> list[tuple[str, int]]:
    """The ``bt_lab`` modules ``module`` imports, with the line of each import; relative imports resolved,
    ``from package import name`` taken as the submodule ``package.name`` where there is one."""
    is_package = any(m.startswith(module + ".") for m in modules) or module == "bt_lab"
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names if a.name.split(".")[0] == "bt_lab"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if is_package else module.split(".")[:-1]
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "bt_lab":
                continue
            subs = [f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in modules]
            out += [(s, node.lineno) for s in subs] or [(target, node.lineno)]
    return out


def layer_of(module: str) -> str | None:
    """``bt_lab.run.session`` -> ``run``, ``bt_lab.clock`` -> ``clock``; the package itself has none."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def node_of(module: str) -> str | None:
    """The node of the layer graph a module belongs to: its layer, or the exception module on its own."""
    return EXCEPTION if module == EXCEPTION or module.startswith(EXCEPTION + ".") else layer_of(module)


def layer_problems(sources: dict[str, str], layers: list[str]) -> list[str]:
    """Every upward import, every module outside the table, every cycle between layers, as readable lines."""
    rank = {name: i for i, name in enumerate(layers)}
    modules = set(sources)
    problems = []
    edges: dict[str, dict[str, str]] = {}  # importer node -> imported node -> an example "file:line"
    for module, source in sorted(sources.items()):
        here = layer_of(module)
        if here is None:  # bt_lab/__init__.py: holds the version; it must import no layer
            problems += [f"{module}:{line} imports {target}: the package's __init__ imports no layer"
                         for target, line in imports_of(module, source, modules)]
            continue
        if here not in rank:
            problems.append(f"{module}: its layer '{here}' is not in docs/architecture.md's table")
            continue
        for target, line in imports_of(module, source, modules):
            if target == "bt_lab":  # the package itself (its version): it imports no layer (its own check)
                continue
            there = layer_of(target)
            if there is None or there not in rank:
                problems.append(f"{module}:{line} imports {target}, which is in no layer of the table")
                continue
            if module == EXCEPTION:
                problems.append(f"{module}:{line} imports {target}: the journal's schema imports only the "
                                "standard library (lower layers import it)")
            elif rank[there] > rank[here] and node_of(target) != EXCEPTION:
                problems.append(f"{module}:{line} imports {target}: '{here}' may not import the lower layer "
                                f"'{there}'")
            a, b = node_of(module), node_of(target)
            if a is not None and b is not None and a != b:
                edges.setdefault(a, {}).setdefault(b, f"{module}:{line}")
    problems += [f"import cycle between layers: {cycle}" for cycle in cycles(edges)]
    return problems


def cycles(edges: dict[str, dict[str, str]]) -> list[str]:
    """One line per cycle found by a depth-first walk: ``a -> b (at file:line) -> a (at ...)``."""
    found, state = [], {}
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(edges.get(node, {})):
            if state.get(nxt) == "open":
                loop = stack[stack.index(nxt):] + [nxt]
                found.append(" -> ".join(f"{x} (at {edges[p][x]})" if i else x
                                         for i, (p, x) in enumerate(zip([None] + loop, loop))))
            elif nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = "done"

    for node in sorted(edges):
        if node not in state:
            visit(node)
    return found


# -- the house -------------------------------------------------------------------------------------------------


def test_the_table_names_every_layer_in_order():
    layers = layer_table(ARCHITECTURE.read_text(encoding="utf-8"))
    assert layers.index("clock") < layers.index("config") < layers.index("tree") < layers.index("run")
    assert layers[-1] == "cli"
    on_disk = {layer_of(m) for m in module_sources()} - {None}
    assert on_disk <= set(layers), f"layers on disk missing from the table: {sorted(on_disk - set(layers))}"


def test_no_module_imports_a_lower_layer_and_the_layers_have_no_cycle():
    problems = layer_problems(module_sources(), layer_table(ARCHITECTURE.read_text(encoding="utf-8")))
    assert not problems, "\n".join(problems)


def test_the_exception_is_imported_from_below_and_imports_only_the_standard_library():
    sources = module_sources()
    modules = set(sources)
    importers = {m for m, s in sources.items() if any(t == EXCEPTION for t, _ in imports_of(m, s, modules))}
    assert any(layer_of(m) == "tree" for m in importers), "the documented exception is no longer used as one"
    assert imports_of(EXCEPTION, sources[EXCEPTION], modules) == []


# -- the checker itself: each rule fails where it should ---------------------------------------------------------

LAYERS = ["clock", "config", "tree", "run", "cli"]


def _problems(**sources: str) -> list[str]:
    return layer_problems({name.replace("__", "."): text for name, text in sources.items()}, LAYERS)


def test_an_upward_import_is_named_with_its_file_and_line():
    problems = _problems(bt_lab__config__lab="import os\n\nfrom bt_lab.tree.loader import load_protocol\n",
                         bt_lab__tree__loader="from bt_lab.config.lab import Lab\n")
    assert problems == ["bt_lab.config.lab:3 imports bt_lab.tree.loader: 'config' may not import the lower "
                        "layer 'tree'",
                        "import cycle between layers: config -> tree (at bt_lab.config.lab:3) -> "
                        "config (at bt_lab.tree.loader:1)"]


@pytest.mark.parametrize("source", [
    "def f():\n    from bt_lab.run import session\n",  # lazily, inside a function
    "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import bt_lab.run.session\n",  # for types only
    "from ..run.session import main\n",  # relative
])
def test_every_form_of_import_counts(source):
    problems = _problems(bt_lab__tree__leaves=source, bt_lab__run__session="x = 1\n")
    assert len(problems) == 1 and problems[0].startswith("bt_lab.tree.leaves:") and "'run'" in problems[0]


def test_the_exception_may_be_imported_from_below_but_may_not_import_a_layer():
    fine = _problems(bt_lab__tree__ledger="from bt_lab.run import events as ev\n",
                     bt_lab__run__events="import json\n")
    assert fine == []
    cyclic = _problems(bt_lab__tree__ledger="from bt_lab.run.events import parse\n",
                       bt_lab__run__events="from bt_lab.tree.ledger import totals\n")
    assert cyclic[0] == ("bt_lab.run.events:1 imports bt_lab.tree.ledger: the journal's schema imports only the "
                         "standard library (lower layers import it)")
    assert cyclic[1].startswith("import cycle between layers: bt_lab.run.events -> tree")


def test_a_module_outside_the_table_is_named():
    assert _problems(bt_lab__vision__seg="x = 1\n") == [
        "bt_lab.vision.seg: its layer 'vision' is not in docs/architecture.md's table"]


def test_a_downward_import_is_fine():
    assert _problems(bt_lab__run__session="from bt_lab.tree.loader import load_protocol\nimport bt_lab.clock\n",
                     bt_lab__tree__loader="from bt_lab.config import located\n",
                     bt_lab__config__located="x = 1\n", bt_lab__clock="x = 1\n") == []
