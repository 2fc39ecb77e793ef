"""The protocol tree as the report shows it, and each node's outcome rebuilt from the journal.

The tree comes, best first, from the journal's ``tree`` event (``tree_snapshot``: the expanded protocol
tree, written at the start of every run), else from the protocol file ``run_started`` names (if it still
matches the journal's paths), else from the paths the journal names. Outcomes come from the nodes' own
``node_finished`` events (``path``, ``status`` SUCCESS or FAILURE, ``reason``; one a node a round) and the
conditions' ``check`` events; a node without a record is interrupted when it holds an action still open
where its session ended, else not reached.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

from bt_lab.tree.registry import node_type

from .. import events as ev
from .reading import RunFolder
from .summary import actions, run_status

__all__ = ["TreeNode", "Outcome", "tree_snapshot", "build_tree", "node_outcomes", "node_path"]

CONDITION_PARAMS = ("until", "while")  # a condition's path is <holder>/<param>
NODE_EVENTS = (ev.NodeFinished,)  # a node's own outcome (tree.replay): path, node, name, status, reason


@dataclass
class TreeNode:
    """A node of the protocol tree as the report shows it. ``role`` is ``child`` or, for a condition
    held by a decorator or a wait, the parameter's name (``until``, ``while``)."""

    path: str
    type: str
    kind: str
    name: str
    role: str = "child"
    children: list[TreeNode] = field(default_factory=list)

    def walk(self):
        yield self
        for c in self.children:
            yield from c.walk()


def tree_snapshot(root_spec) -> dict:
    """The fields of the ``tree`` event: ``nodes``, the expanded protocol tree depth first, each with
    ``path``, ``parent`` (None for the root), ``type``, ``kind``, ``name``, ``role`` and ``params`` (its own
    parameters: the stable identity of ``run.fingerprint``).
    ``root_spec`` is a ``tree.loader.NodeSpec``."""
    nodes: list[dict] = []

    def visit(spec, parent, role):
        from ..fingerprint import node_params

        nodes.append({"path": spec.path, "parent": parent, "type": spec.type, "kind": spec.kind,
                      "name": spec.name, "role": role, "params": node_params(spec)})
        for key, value in spec.params.items():
            if hasattr(value, "walk") and hasattr(value, "path"):
                visit(value, spec.path, key)
        for child in spec.children:
            visit(child, spec.path, "child")

    visit(root_spec, None, "child")
    return {"nodes": nodes}


def _tree_from_nodes(nodes: list[dict]) -> TreeNode | None:
    by_path: dict[str, TreeNode] = {}
    root = None
    for n in nodes:
        node = TreeNode(str(n.get("path")), str(n.get("type", "?")), str(n.get("kind", "?")),
                        str(n.get("name", n.get("path"))), str(n.get("role", "child")))
        by_path[node.path] = node
        parent_path = n.get("parent")
        parent = by_path.get(parent_path) if parent_path is not None else None
        if parent is not None:
            parent.children.append(node)
        elif root is None:
            root = node
    return root


def _tree_from_protocol(run: RunFolder) -> tuple[TreeNode | None, str]:
    """Re-read the protocol the run names (``run_started.protocol``). Returns the tree and a note."""
    started = run.first(ev.RunStarted)
    path = started.get("protocol") if started is not None else None
    if not path:
        return None, "the journal does not name the protocol file"
    if not os.path.exists(path):
        return None, f"the protocol file {path} is not found from here"
    from bt_lab.config.located import ConfigError
    from bt_lab.tree.loader import load_protocol

    lab = None
    lab_path = started.get("lab") if started is not None else None
    if lab_path and os.path.exists(lab_path):
        try:
            from bt_lab.config.lab import load_lab

            lab = load_lab(lab_path)
        except (ConfigError, OSError):
            lab = None
    try:
        protocol = load_protocol(path, lab=lab)
    except (ConfigError, OSError) as exc:
        return None, f"the protocol file {path} no longer loads: {str(exc).splitlines()[0] if str(exc) else exc}"
    note = f"tree re-read from {path}"
    journal = run.folder / "journal.jsonl"
    if journal.exists() and os.path.getmtime(path) > journal.stat().st_mtime:
        note += " (the file changed after the run: the tree shown is today's)"
    return _tree_from_nodes(tree_snapshot(protocol.root)["nodes"]), note


def _tree_from_paths(run: RunFolder) -> TreeNode:
    """A tree of the paths the journal names, when nothing better is known."""
    kinds: dict[str, str] = {}
    names: dict[str, str] = {}
    for e in run.events:
        p = node_path(e)
        if p:
            if isinstance(e, NODE_EVENTS) and e.node:
                kinds[p] = str(e.node)
                names[p] = str(e.name or names.get(p) or p.rsplit("/", 1)[-1])
                continue
            kinds.setdefault(p, str(e.get("skill") or e.get("node") or e.get("kind") or "?"))
            what = [str(e.get(k)) for k in ("skill", "object", "reagent", "relay", "name", "probe") if e.get(k)]
            if what and p not in names:
                names[p] = " ".join(what)
    root = TreeNode("root", kinds.get("root", "?"), "composite", names.get("root", "root"))
    by_path = {"root": root}
    for p in sorted(kinds, key=lambda s: [(0, int(x)) if x.isdigit() else (1, x) for x in s.split("/")]):
        parts = p.split("/")
        if parts[0] != "root":
            parts = ["root"] + parts
        for i in range(2, len(parts) + 1):
            sub = "/".join(parts[:i])
            if sub not in by_path:
                role = parts[i - 1] if parts[i - 1] in CONDITION_PARAMS else "child"
                node = TreeNode(sub, kinds.get(sub, "?"), "?", names.get(sub, parts[i - 1]), role)
                by_path["/".join(parts[:i - 1])].children.append(node)
                by_path[sub] = node
    return root


def build_tree(run: RunFolder) -> tuple[TreeNode, str]:
    event = run.first(ev.Tree)
    if event and isinstance(event.get("nodes"), list) and event.get("nodes"):
        root = _tree_from_nodes(event.get("nodes"))
        if root is not None:
            return root, "tree from the journal"
    root, note = _tree_from_protocol(run)
    if root is not None:
        known = {n.path for n in root.walk()}
        strangers = sorted({p for p in map(node_path, run.events) if p and p not in known})
        if not strangers:
            return root, note
        note = (f"{note}, but the journal names paths it does not have ({', '.join(strangers[:3])}"
                f"{', ...' if len(strangers) > 3 else ''}): the file no longer matches the run")
    return _tree_from_paths(run), f"{note}; showing the paths the journal names"


@dataclass
class Outcome:
    """A node's outcome: ``status`` is success, failure, interrupted, incomplete, not reached or
    unknown; ``inferred`` when it follows from the tree's logic rather than from the node's own events;
    ``attempts`` and ``failures`` count what the journal saw; ``reason`` of the last failure;
    ``last`` the time of its last event (s since the start)."""

    status: str = "unknown"
    inferred: bool = False
    attempts: int = 0
    failures: int = 0
    reason: str | None = None
    last: float | None = None


def node_path(e: ev.Event) -> str | None:
    if isinstance(e, ev.Check) and e.get("check_id"):
        return str(e.get("check_id")).split("#")[0]
    if e.get("path"):
        return str(e.get("path"))
    if e.get("action_id"):
        return str(e.get("action_id")).split("#")[0]
    return None



def _held_on_success(holder_type: str, role: str) -> bool:
    """Whether a node of type ``holder_type`` succeeds only once its condition ``role`` holds (a wait's or a
    repeat's ``until``): the node type's record says so of the parameter (``Param.held_on_success``)."""
    t = node_type(holder_type)
    p = t.param(role) if t is not None else None
    return p is not None and p.held_on_success


def node_outcomes(root: TreeNode, run: RunFolder) -> dict[str, Outcome]:
    """Each node's outcome, by tree path, from the nodes' own ``node_finished`` events (the last one of a
    path wins; a loop's body has one a round) and the conditions' ``check`` events. A node without any
    record is interrupted if it holds an action still open at the end (or at a session's end), else not
    reached; a wait's or a loop's condition (it writes no record of its own) held when its holder
    succeeded."""
    out = {n.path: Outcome() for n in root.walk()}
    status_of_run = run_status(run)[0]
    for e in run.events:
        if not isinstance(e, (*NODE_EVENTS, ev.Check)):
            continue
        path = node_path(e)
        if path is None:
            continue
        o = out.setdefault(path, Outcome())
        o.attempts += 1
        status = str(e.status).lower()
        o.status = status if status in ("success", "failure") else "interrupted"
        if o.status == "failure":
            o.failures += 1
            o.reason = e.get("reason") or o.reason
        o.last = run.rel(e.get("time", run.t0))
    open_paths = {str(a["path"] or a["id"].split("#")[0]) for a in actions(run) if a["ok"] is None}
    holders = {c.path: n for n in root.walk() for c in n.children}
    for node in root.walk():
        o = out[node.path]
        if o.attempts:
            continue
        holder = holders.get(node.path)
        if node.role != "child" and holder is not None:
            held = out[holder.path].status == "success" and _held_on_success(holder.type, node.role)
            o.status, o.inferred = ("success", True) if held else ("unknown", False)
            continue
        below = [n for n in node.walk() if n is not node]
        if node.path in open_paths or any(n.path in open_paths for n in below):
            o.status = "interrupted"
        elif any(out[n.path].attempts for n in below):
            # ran but did not finish: it was running when the run ended
            o.status = "interrupted" if status_of_run != "success" else "success"
            o.inferred = status_of_run == "success"
        else:
            o.status = "not reached"
    return out
