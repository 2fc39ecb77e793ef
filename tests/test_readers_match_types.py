"""The report's readers and the 3D view match journal events on their type (``isinstance(e, ev.ActionStarted)``,
tuples of classes), never on their name as a string (docs/architecture.md: "every reader parses a line with
``events.parse`` and matches on the type").

The sources are parsed with ``ast`` (never imported) and each comparison is checked: no event name of
``events.EVENTS`` compared with ``==``, ``!=``, ``in``, ``not in`` (alone or in a tuple, list or set), no
event's name (``e.get("event")``, ``e["event"]``, ``e.event``, ``e.EVENT``) compared or tested with
``startswith``, no ``startswith("action_")`` on a prefix of event names, no tuple of event names. An action's
``kind`` shares a word with an event (``image``): a comparison with a ``kind`` is not a name's.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from bt_lab.run.events import EVENTS

ROOT = Path(__file__).resolve().parents[1]
READERS = sorted((ROOT / "bt_lab" / "run" / "report").glob("*.py")) + [ROOT / "bt_lab" / "run" / "view.py"]
NAMES = set(EVENTS)
COMPARE_OPS = (ast.Eq, ast.NotEq, ast.In, ast.NotIn)


def _reads_key(node: ast.AST, keys: tuple[str, ...]) -> bool:
    """``x.get("k", ...)``, ``x["k"]`` or ``x.k`` for a key of ``keys``."""
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "get" \
            and node.args and isinstance(node.args[0], ast.Constant) and node.args[0].value in keys:
        return True
    if isinstance(node, ast.Subscript) and isinstance(node.slice, ast.Constant) and node.slice.value in keys:
        return True
    if isinstance(node, ast.Attribute) and node.attr in keys:
        return True
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "str" and node.args:
        return _reads_key(node.args[0], keys)
    return False


def _event_names_in(node: ast.AST) -> list[str]:
    """The event names ``node`` is, or holds as a tuple, list or set of constants."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in NAMES:
        return [node.value]
    if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
        return [n for elt in node.elts for n in _event_names_in(elt)]
    return []


def name_matches(source: str) -> list[tuple[int, str]]:
    """Each place ``source`` matches an event by its name: (line, what)."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Compare) and all(isinstance(op, COMPARE_OPS) for op in node.ops):
            operands = [node.left, *node.comparators]
            if any(_reads_key(o, ("event", "EVENT")) for o in operands):
                found.append((node.lineno, "compares an event's name"))
            elif not any(_reads_key(o, ("kind",)) for o in operands):
                names = [n for o in operands for n in _event_names_in(o)]
                if names:
                    found.append((node.lineno, f"compares with {', '.join(names)}"))
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) \
                and node.func.attr in ("startswith", "endswith"):
            if _reads_key(node.func.value, ("event", "EVENT")):
                found.append((node.lineno, f"{node.func.attr} on an event's name"))
            prefixes = [a.value for a in node.args if isinstance(a, ast.Constant) and isinstance(a.value, str)]
            if any(p.endswith("_") and any(n.startswith(p) for n in NAMES) for p in prefixes):
                found.append((node.lineno, f"{node.func.attr}({', '.join(map(repr, prefixes))})"))
        elif isinstance(node, (ast.Tuple, ast.List, ast.Set)) and node.elts \
                and len(_event_names_in(node)) == len(node.elts):
            found.append((node.lineno, f"a {type(node).__name__.lower()} of event names"))
    return sorted(set(found))


@pytest.mark.parametrize("path", READERS, ids=lambda p: str(p.relative_to(ROOT)))
def test_readers_match_events_on_their_type(path):
    found = name_matches(path.read_text(encoding="utf-8"))
    assert not found, "\n".join(f"{path.relative_to(ROOT)}:{line}: {what}: match on the event's type "
                                f"(isinstance(e, ev.X))" for line, what in found)


def test_the_scan_finds_each_way_of_matching_a_name():
    """The scan is not vacuous: each of the ways the readers once matched names is found, and the ways that
    are not a match on a name (a kind, a type, the log's list of every name) are not."""
    caught = '''
SESSION_EVENTS = ("run_started", "run_resumed")
if e.get("event") == "action_started": pass
if name in ("leaf_failed", "error"): pass
if name == "interrupted_marked_done": pass
if e.get("event") in NODE_EVENTS: pass
if later["event"] == "x": pass
if e.get("event", "").startswith("action_"): pass
if name.startswith("action_"): pass
if str(e.get("event")) != "tree": pass
'''
    assert sorted({line for line, _ in name_matches(caught)}) == list(range(2, 11))
    fine = '''
LOG = (ev.LeafFailed, ev.Error)
if isinstance(e, (ev.ActionStarted, ev.ActionFinished)): pass
if e.get("kind") != "image": pass
if a["kind"] == "image": pass
if e.kind == "image": pass
names = sorted({str(e.get("event")) for e in run.events})
if key in ("skill", "object", "reagent"): pass
out = {"error": str(exc)}
'''
    assert name_matches(fine) == []
