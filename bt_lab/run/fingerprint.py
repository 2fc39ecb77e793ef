"""The run's fingerprint, and stable node identity for a resume across a changed tree.

``run_started`` records ``fingerprint(protocol, lab)``: a SHA-256 of the expanded tree (every node's
path, type and own parameters), of every file the protocol read (the main file and its includes) and of
the lab file. ``bt-lab resume`` computes it again and refuses (exit 2) a changed tree, file or lab with a
short diff, unless the operator passes ``--accept-changes``.

With ``--accept-changes`` the journal's nodes are matched to the new tree by a **stable identity**, never
by position alone: a node's identity is its parent's identity, its type, its own parameters (a dispense's
reagent and volume, a loop's ``times``/``at_most``; not its children) and its rank among the siblings of
that same type and parameters. A node inserted before others leaves their identities alone (they keep
what they did, and the loops their rounds); a node whose parameters changed (4 mL -> 8 mL) is a new node:
what its old self did stays in the journal, and it runs in the rounds still to come.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from . import events as ev

__all__ = ["fingerprint", "identities", "path_map", "translate_events", "tree_diff", "changed_parts"]

ID_FIELDS = ("action_id", "node_id", "check_id", "wait_id")


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _file_sha(path) -> str:
    try:
        return _sha(Path(path).read_bytes())
    except OSError:
        return "unreadable"


def node_params(spec) -> dict:
    """A node's own parameters as plain JSON (conditions, which are nodes of their own, left out)."""
    out = {}
    for k, v in spec.params.items():
        if hasattr(v, "walk") and hasattr(v, "path"):
            continue
        out[k] = v if isinstance(v, (str, int, float, bool)) or v is None else str(v)
    return out


def fingerprint(protocol, lab, snapshot: dict | None = None) -> dict:
    from .report import tree_snapshot

    nodes = (snapshot or tree_snapshot(protocol.root))["nodes"]
    tree = json.dumps([[n["path"], n["type"], n.get("role"), n.get("params", {})] for n in nodes],
                      sort_keys=True, default=str)
    lab_path = getattr(lab, "path", None)
    return {"tree": _sha(tree.encode()),
            "files": {str(Path(f).resolve()): _file_sha(f) for f in protocol.files},
            "lab": {str(Path(lab_path).resolve()) if lab_path else "": _file_sha(lab_path) if lab_path else ""}}


def changed_parts(old: dict, new: dict) -> list[str]:
    """What differs between two fingerprints, in words."""
    out = []
    if old.get("tree") != new.get("tree"):
        out.append("the expanded tree")
    for key, what in (("files", "protocol file"), ("lab", "lab file")):
        a, b = old.get(key) or {}, new.get(key) or {}
        for f in sorted(set(a) | set(b)):
            if a.get(f) != b.get(f):
                state = "is new" if f not in a else "is gone" if f not in b else "changed"
                out.append(f"{what} {f} {state}")
    return out


def identities(nodes: list[dict]) -> dict[str, str]:
    """path -> stable identity, for a ``tree`` event's ``nodes`` (depth first, parents before children)."""
    ident: dict[str, str] = {}
    seen: dict[str, int] = {}
    for n in nodes:
        parent_path = n.get("parent")
        parent = ident.get(parent_path, "") if parent_path is not None else ""
        own = json.dumps([n.get("type"), n.get("role", "child"), n.get("params", {})], sort_keys=True, default=str)
        key = parent + "/" + own
        rank = seen.get(key, 0)
        seen[key] = rank + 1
        ident[n["path"]] = f"{key}~{rank}"
    return ident


def path_map(old_nodes: list[dict], new_nodes: list[dict]) -> dict[str, str | None]:
    """Old path -> new path of the node with the same identity (None: no such node any more).

    A node whose own parameters changed (4 mL -> 8 mL) keeps its place: an old node without a match is
    paired, in order, with an unmatched new node of the same type and role under the same (matched)
    parent. What it finished stays finished (a round in progress is not dosed twice); the rounds to come
    use the new parameters."""
    new_by_id = {i: p for p, i in identities(new_nodes).items()}
    mapping = {p: new_by_id.get(i) for p, i in identities(old_nodes).items()}
    taken = {p for p in mapping.values() if p is not None}
    free: dict[tuple, list[str]] = {}
    for n in new_nodes:
        if n["path"] not in taken:
            free.setdefault((n.get("parent"), n.get("type"), n.get("role", "child")), []).append(n["path"])
    for n in old_nodes:  # parents come first, so a changed parent's children can follow it
        if mapping.get(n["path"]) is not None:
            continue
        parent_path = n.get("parent")
        parent = mapping.get(parent_path) if parent_path is not None else None
        spot = free.get((parent, n.get("type"), n.get("role", "child")))
        if spot:
            mapping[n["path"]] = spot.pop(0)
    return mapping


def tree_diff(old_nodes: list[dict], new_nodes: list[dict], limit: int = 12) -> list[tuple[dict | None, str]]:
    """A short diff: (new node or None, text) for each node gone, new or moved, at most ``limit``."""
    old_ids, new_ids = identities(old_nodes), identities(new_nodes)
    mapping = path_map(old_nodes, new_nodes)
    back = {new: old for old, new in mapping.items() if new is not None}
    new_by_path = {n["path"]: n for n in new_nodes}
    old_by_path = {n["path"]: n for n in old_nodes}
    out: list[tuple[dict | None, str]] = []
    for p in old_ids:
        if mapping.get(p) is None:
            n = old_by_path[p]
            out.append((None, f"- {p} {n.get('type')} {_params_text(n)} ({n.get('name')})"))
    for p, i in new_ids.items():
        n = new_by_path[p]
        old = back.get(p)
        if old is None:
            out.append((n, f"+ {p} {n.get('type')} {_params_text(n)} ({n.get('name')})"))
        elif old_ids[old] != i and old_by_path[old].get("params") != n.get("params"):
            out.append((n, f"~ {old} {n.get('type')} {_params_text(old_by_path[old])} is now {p} "
                           f"{_params_text(n)} ({n.get('name')})"))
        elif old != p:
            out.append((n, f"~ {old} is now {p} ({n.get('name')})"))
    more = len(out) - limit
    out = out[:limit]
    if more > 0:
        out.append((None, f"... and {more} more"))
    return out


def _params_text(n: dict) -> str:
    return json.dumps(n.get("params", {}), sort_keys=True, default=str)


def _rename(value, mapping: dict[str, str | None]):
    if not isinstance(value, str):
        return value
    base, sep, rounds = value.partition("#")
    if base not in mapping:
        return value
    new = mapping[base]
    return (new if new is not None else f"gone:{base}") + sep + rounds


def _typed(e) -> ev.Event | None:
    try:
        return ev.parse(e)
    except ev.EventError:
        return None


def _tree(e) -> list[dict] | None:
    """The nodes of a ``tree`` event (an era of node ids starts there); None for any other event."""
    t = _typed(e)
    return t.nodes if isinstance(t, ev.Tree) and isinstance(t.nodes, list) else None


def translate_events(events: list[dict], new_nodes: list[dict]) -> list[dict]:
    """The journal's events with every node and action id of an earlier tree renamed to the node of the
    same identity in ``new_nodes`` (ids of nodes that are gone become ``gone:...`` and match nothing).
    Each ``tree`` event starts an era; ids recorded in an era are carried through every later tree."""
    eras: list[tuple[list[dict] | None, list[dict]]] = []
    for e in events:
        tree = _tree(e)
        if tree is not None:
            eras.append((tree, [e]))
        elif eras:
            eras[-1][1].append(e)
        else:
            eras.append((None, [e]))
    pending: list[dict] = []
    for k, (nodes, evs) in enumerate(eras):
        pending = pending + evs
        target = eras[k + 1][0] if k + 1 < len(eras) else new_nodes
        if nodes is None or target is None:
            continue
        mapping = path_map(nodes, target)
        if all(old == new for old, new in mapping.items()) and len(nodes) == len(target):
            continue
        renamed = []
        for e in pending:
            if isinstance(_typed(e), ev.Tree):
                renamed.append(e)
                continue
            e = dict(e)
            for f in ID_FIELDS + ("path",):
                if f in e:
                    e[f] = _rename(e[f], mapping)
            renamed.append(e)
        pending = renamed
    return pending
