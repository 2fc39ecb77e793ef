"""A run folder's results and its self-contained HTML report.

``summarise_results(folder)`` reads the run folder's data files (``journal.jsonl``, ``data/titration.csv``,
``data/colour.csv``) and gives what a chemist wants on the first page: the titration's inflection points
(found by ``drivers.titration.find_inflections`` from the run's own curve), the final pH, the volume
dispensed per reagent, the images per vial with their final delta E, the motions and the failures. It
never raises on a torn or malformed file (a killed run): bad lines and rows are skipped and counted.

``write_report(folder)`` writes ``folder/report.html``: one page with no external resource (inline CSS,
plots as inline SVG drawn here, images as base64 PNG thumbnails downscaled with OpenCV, a few lines of
inline JS to filter the device log). Sections: the header, the tree with each node's outcome, the
timeline, the titration curve with its first derivative, colour delta E per vial with the images, and
the device log.

Conventions: times are seconds of the run's clock since the ``run_started`` event; volumes are mL (the
volume a dispenser reports as delivered); delta E is CIE76 against the vial's first image.

The tree comes, best first, from a ``tree`` event (``tree_snapshot``: the expanded protocol tree, written
at the start of the run), else from the protocol file ``run_started`` names (if it still matches the
journal's paths), else from the paths the journal names. Outcomes come from the nodes' ``node_finished``
events (``path``, ``status`` SUCCESS or FAILURE, ``reason``; one a node a round) and the conditions'
``check`` events; a journal without them (an older run) has outcomes derived from the action,
measurement and failure events and the tree's logic, marked "inferred".
"""

from __future__ import annotations

import argparse
import base64
import csv
import html
import json
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from bt_lab.drivers.titration import find_inflections, ph_first_derivative
from bt_lab.tree.ledger import dispensed as ledger_dispensed

from .journal import well_formed

__all__ = ["RunFolder", "NotARunFolder", "read_run", "summarise_results", "write_report", "main_report",
           "tree_snapshot", "node_outcomes"]

#: action kinds of the timeline, top to bottom, and their colours
ACTION_KINDS = ("motion", "dispense", "relay", "image")
KIND_COLOURS = {"motion": "#4e79a7", "dispense": "#59a14f", "relay": "#f28e2b", "image": "#b07aa1"}
SERIES_COLOURS = ("#4e79a7", "#e15759", "#59a14f", "#f28e2b", "#b07aa1", "#76b7b2", "#edc948", "#9c755f")
THUMB_WIDTH_PX = 160
CONDITION_PARAMS = ("until", "while")  # a condition's path is <holder>/<param>
SESSION_EVENTS = ("run_started", "run_resumed")
NODE_EVENTS = ("node_finished",)  # a node's own outcome (tree.replay): path, node, name, status, reason
MAX_THUMBNAILS = 60  # per report: a long run's images are thinned evenly, first and last kept


class NotARunFolder(ValueError):
    """The folder holds neither ``journal.jsonl`` nor ``summary.json``."""


# ---------------------------------------------------------------------------------------------------------
# Reading a run folder


@dataclass
class RunFolder:
    """What a run folder holds, read leniently.

    ``events``: the journal's complete lines, in order; ``torn_lines``: lines that were not JSON (a run
    killed mid-write leaves one at the end). ``summary``: ``summary.json`` or None (a killed run has
    none). ``titration``: rows of ``data/titration.csv`` as dicts of floats (``total_dispensed_ml``,
    ``measured_pH``, ``time_s``, ``temperature_C``; None where empty); ``colour``: rows of
    ``data/colour.csv`` (``time_s``, ``vial``, ``L``, ``a``, ``b``, ``delta_e``). ``t0``: the run clock at
    ``run_started`` (s)."""

    folder: Path
    events: list[dict]
    torn_lines: int
    summary: dict | None
    titration: list[dict]
    colour: list[dict]
    bad_rows: int = 0
    t0: float = 0.0
    t_end: float = 0.0

    def of(self, *names: str) -> list[dict]:
        return [e for e in self.events if e.get("event") in names]

    def first(self, name: str) -> dict | None:
        for e in self.events:
            if e.get("event") == name:
                return e
        return None

    def last(self, name: str) -> dict | None:
        for e in reversed(self.events):
            if e.get("event") == name:
                return e
        return None

    def rel(self, t) -> float:
        """Run-clock time ``t`` as seconds since the run started (a line without a time: 0)."""
        t = _float(t)
        return 0.0 if t is None else t - self.t0


def _float(text) -> float | None:
    if text is None or text == "":
        return None
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def _read_csv(path: Path, numeric: Iterable[str], required: Iterable[str]) -> tuple[list[dict], int]:
    """Rows of a CSV with a header; rows missing a required value (a torn last row) are counted, not kept."""
    if not path.exists():
        return [], 0
    rows, bad = [], 0
    with open(path, newline="", encoding="utf-8", errors="replace") as fh:
        for raw in csv.DictReader(fh):
            row = {k: raw.get(k) for k in raw if k is not None}
            for k in numeric:
                row[k] = _float(row.get(k))
            if any(row.get(k) in (None, "") for k in required):
                bad += 1
                continue
            rows.append(row)
    return rows, bad


def read_run(folder) -> RunFolder:
    """Read a run folder. Raises ``NotARunFolder`` when it has no journal and no summary."""
    folder = Path(folder)
    journal = folder / "journal.jsonl"
    summary_path = folder / "summary.json"
    if not folder.is_dir():
        raise NotARunFolder(f"{folder}: no such directory")
    if not journal.exists() and not summary_path.exists():
        raise NotARunFolder(f"{folder}: not a run folder (no journal.jsonl or summary.json)")
    events, torn = [], 0
    if journal.exists():
        for line in journal.read_text(encoding="utf-8", errors="replace").splitlines():
            if not line.strip():
                continue
            try:
                event = json.loads(line)
            except json.JSONDecodeError:
                torn += 1
                continue
            if well_formed(event):
                events.append(event)
            else:
                torn += 1
    summary = None
    if summary_path.exists():
        try:
            summary = json.loads(summary_path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError):
            summary = None
        if not isinstance(summary, dict):
            summary = None
    titration, bad_t = _read_csv(folder / "data" / "titration.csv",
                                 ("total_dispensed_ml", "measured_pH", "pH_first_derivative", "time_s",
                                  "temperature_C"), ("total_dispensed_ml", "measured_pH"))
    colour, bad_c = _read_csv(folder / "data" / "colour.csv", ("time_s", "L", "a", "b", "delta_e"),
                              ("time_s", "vial", "delta_e"))
    times = [t for t in (_float(e.get("time")) for e in events) if t is not None]
    started = next((e for e in events if e.get("event") == "run_started"), None)
    t0 = _float(started.get("time")) if started else None
    if t0 is None:
        t0 = min(times) if times else 0.0
    t_end = max(times) if times else t0
    return RunFolder(folder, events, torn, summary, titration, colour, bad_t + bad_c, t0, t_end)


# ---------------------------------------------------------------------------------------------------------
# Results


def titration_curve(rows: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """The curve for analysis: volumes strictly increasing; at a repeated volume the last reading counts
    (a retried reading replaces the one before); a row whose volume went back is dropped."""
    v: list[float] = []
    p: list[float] = []
    for row in rows:
        vol, ph = row["total_dispensed_ml"], row["measured_pH"]
        if v and vol == v[-1]:
            p[-1] = ph
        elif not v or vol > v[-1]:
            v.append(vol)
            p.append(ph)
    return np.asarray(v, dtype=float), np.asarray(p, dtype=float)


def _titrant(run: RunFolder) -> str | None:
    """The reagent dispensed last before the pH readings (the one the journal's titration column counts)."""
    named = [e["titrant"] for e in run.of("measurement") if e.get("kind") == "ph" and e.get("titrant")]
    if named:
        return named[-1]
    counts: dict[str, int] = {}
    last = None
    for e in run.events:
        if e.get("event") == "action_finished" and e.get("kind") == "dispense" and e.get("ok"):
            last = e.get("reagent")
        elif e.get("event") == "measurement" and e.get("kind") == "ph" and last:
            counts[last] = counts.get(last, 0) + 1
    return max(counts, key=counts.get) if counts else None


def _analyse_titration(run: RunFolder) -> dict:
    v, p = titration_curve(run.titration)
    out: dict[str, Any] = {"volumes_ml": v, "ph": p, "derivative": None, "inflections": []}
    if len(v) >= 2:
        out["derivative"] = ph_first_derivative(v, p)
    if len(v) >= 3:
        out["inflections"] = find_inflections(v, p)
    return out


def _r(x, digits=3):
    return None if x is None else round(float(x), digits)


def _dispensed(run: RunFolder) -> tuple[dict[str, float], dict[str, int]]:
    """mL and doses per reagent: ``tree.ledger.dispensed``, the one function every total comes from."""
    return ledger_dispensed(run.events)


def _images(run: RunFolder) -> list[dict]:
    """Every stored image: ``time_s`` (since the start), ``file`` (relative), ``name``, ``vial``, ``delta_e``."""
    out = []
    for e in run.of("action_finished"):
        if e.get("kind") != "image" or not e.get("ok") or not e.get("file"):
            continue
        out.append({"time_s": run.rel(e.get("time", run.t0)), "file": str(e["file"]), "name": e.get("name"),
                    "vial": e.get("vial"), "delta_e": _float(e.get("delta_e"))})
    return out


def _colour_series(run: RunFolder) -> dict[str, list[tuple[float, float]]]:
    """Delta E over time (s since the start) per vial: from data/colour.csv, else from the image events."""
    series: dict[str, list[tuple[float, float]]] = {}
    if run.colour:
        for row in run.colour:
            series.setdefault(row["vial"], []).append((run.rel(row["time_s"]), row["delta_e"]))
    else:
        for im in _images(run):
            if im["vial"] is not None and im["delta_e"] is not None:
                series.setdefault(im["vial"], []).append((im["time_s"], im["delta_e"]))
    return series


def _actions(run: RunFolder) -> list[dict]:
    """Actions paired start to finish by ``action_id`` within a session: ``start``/``end`` (s since the
    start; ``end`` is None when unfinished, and then ``cut`` is where its session, or the journal, ended),
    ``kind``, ``ok`` (None when unfinished), ``id``, and the ``started``/``finished`` events."""
    open_: dict[str, list[dict]] = {}
    out: list[dict] = []
    for e in run.events:
        name = e.get("event")
        t = run.rel(e.get("time"))
        if name in SESSION_EVENTS:  # what a killed session left open ended there; a resume starts afresh
            for items in open_.values():
                for item in items:
                    item["cut"] = t
            open_.clear()
            continue
        if name == "interrupted_marked_done":  # the operator said a killed action had finished
            for item in open_.pop(str(e.get("action_id")), []):
                item.update(end=item["start"], ok=True, marked_done=True,
                            finished=dict(item["started"] or {}, event=name, ok=True))
            continue
        if name not in ("action_started", "action_finished"):
            continue
        aid = str(e.get("action_id"))
        if name == "action_started":
            item = {"id": aid, "kind": e.get("kind"), "start": t, "end": None, "ok": None, "path": e.get("path"),
                    "started": e, "finished": None}
            open_.setdefault(aid, []).append(item)
            out.append(item)
        else:
            pending = open_.get(aid)
            if pending:
                item = pending.pop(0)
            else:  # a finish without its start (a journal that starts mid-run)
                item = {"id": aid, "kind": e.get("kind"), "start": t, "end": None, "path": e.get("path"),
                        "started": None}
                out.append(item)
            item.update(end=t, ok=bool(e.get("ok")), finished=e)
    for items in open_.values():
        for item in items:
            item["cut"] = run.rel(run.t_end)
    return out


def summarise_results(folder) -> dict:
    """The run's results, for ``summary.json``'s ``results`` (plain JSON values).

    Keys: ``inflection_points`` (a list of ``{volume_ml, pH}``, by volume; [] without a titration),
    ``titration`` (``titrant``, ``readings``, ``titrant_ml``, ``initial_pH``, ``final_pH``; None without
    pH readings), ``final_pH``, ``final_temperature_C``, ``dispensed_ml`` and ``doses`` per reagent,
    ``images`` per vial (or per image name when no vial: ``count``, ``final_delta_e``, ``files``),
    ``motions`` (``finished``, ``failed``, ``unfinished``, ``by_skill``, ``time_s``), ``actions`` per kind
    (``finished``, ``failed``, ``unfinished``), ``failures`` (``time_s``, ``path``, ``reason``), ``spills``
    (``time_s``, ``path``, ``source``, ``reason``, ``volume_ml``: the simulated world's) and
    ``journal`` (``events``, ``torn_lines``, ``bad_rows``). Never raises on the folder's content; an
    unreadable folder gives ``{"error": ...}``."""
    try:
        run = read_run(folder)
    except (NotARunFolder, OSError) as exc:
        return {"error": str(exc), "inflection_points": []}
    try:
        return _summarise(run)
    except Exception as exc:  # called from the session's finally: a summary must still be written
        return {"error": f"{type(exc).__name__}: {exc}", "inflection_points": []}


def _summarise(run: RunFolder) -> dict:
    results: dict[str, Any] = {}
    analysis = _analyse_titration(run)
    results["inflection_points"] = [{"volume_ml": _r(i.volume_ml), "pH": _r(i.ph)} for i in analysis["inflections"]]
    if run.titration:
        phs = [row["measured_pH"] for row in run.titration]
        results["titration"] = {"titrant": _titrant(run), "readings": len(run.titration),
                                "titrant_ml": _r(run.titration[-1]["total_dispensed_ml"]),
                                "initial_pH": _r(phs[0]), "final_pH": _r(phs[-1])}
    else:
        results["titration"] = None
    ph_readings = [e for e in run.of("measurement") if e.get("kind") == "ph"]
    temps = [e for e in run.of("measurement") if e.get("kind") == "temperature"]
    final_ph = _float(ph_readings[-1].get("value")) if ph_readings else (
        run.titration[-1]["measured_pH"] if run.titration else None)
    results["final_pH"] = _r(final_ph)
    results["final_temperature_C"] = _r(_float(temps[-1].get("value"))) if temps else None
    totals, doses = _dispensed(run)
    results["dispensed_ml"] = {k: _r(v) for k, v in sorted(totals.items())}
    results["doses"] = dict(sorted(doses.items()))
    images: dict[str, dict] = {}
    for im in _images(run):
        key = im["vial"] or im["name"] or "image"
        entry = images.setdefault(key, {"count": 0, "final_delta_e": None, "files": []})
        entry["count"] += 1
        entry["files"].append(im["file"])
        if im["delta_e"] is not None:
            entry["final_delta_e"] = _r(im["delta_e"])
    for vial, points in _colour_series(run).items():  # data/colour.csv has the last word on delta E
        if points:
            images.setdefault(vial, {"count": 0, "final_delta_e": None, "files": []})["final_delta_e"] = \
                _r(points[-1][1])
    results["images"] = images
    actions = _actions(run)
    by_kind: dict[str, dict] = {}
    for a in actions:
        entry = by_kind.setdefault(str(a["kind"]), {"finished": 0, "failed": 0, "unfinished": 0})
        entry["unfinished" if a["ok"] is None else "finished" if a["ok"] else "failed"] += 1
    results["actions"] = by_kind
    motions = [a for a in actions if a["kind"] == "motion"]
    by_skill: dict[str, int] = {}
    for a in motions:
        if a["ok"]:
            skill = (a["finished"] or {}).get("skill") or (a["started"] or {}).get("skill") or "?"
            by_skill[skill] = by_skill.get(skill, 0) + 1
    results["motions"] = {
        "finished": sum(1 for a in motions if a["ok"]),
        "failed": sum(1 for a in motions if a["ok"] is False),
        "unfinished": sum(1 for a in motions if a["ok"] is None),
        "by_skill": by_skill,
        "time_s": _r(sum(a["end"] - a["start"] for a in motions if a["end"] is not None), 2),
    }
    results["failures"] = [{"time_s": _r(run.rel(e.get("time", run.t0)), 2), "path": e.get("path"),
                            "reason": e.get("reason")} for e in run.of("leaf_failed")]
    results["spills"] = [{"time_s": _r(run.rel(e.get("time", run.t0)), 2), "path": e.get("path"),
                          "source": e.get("source"), "reason": e.get("reason"),
                          "volume_ml": _r(_float(e.get("volume_ml")))} for e in run.of("spill")]
    results["journal"] = {"events": len(run.events), "torn_lines": run.torn_lines, "bad_rows": run.bad_rows}
    return results


# ---------------------------------------------------------------------------------------------------------
# The tree and its outcomes


@dataclass
class TreeNode:
    """A node of the protocol tree as the report shows it. ``role`` is ``child`` or, for a condition
    held by a decorator or a wait, the parameter's name (``until``, ``while``)."""

    path: str
    type: str
    kind: str
    name: str
    role: str = "child"
    children: list["TreeNode"] = field(default_factory=list)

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
        from .fingerprint import node_params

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
        parent = by_path.get(n.get("parent")) if n.get("parent") is not None else None
        if parent is not None:
            parent.children.append(node)
        elif root is None:
            root = node
    return root


def _tree_from_protocol(run: RunFolder) -> tuple[TreeNode | None, str]:
    """Re-read the protocol the run names (``run_started.protocol``). Returns the tree and a note."""
    started = run.first("run_started") or {}
    path = started.get("protocol")
    if not path:
        return None, "the journal does not name the protocol file"
    if not os.path.exists(path):
        return None, f"the protocol file {path} is not found from here"
    from bt_lab.config.located import ConfigError
    from bt_lab.tree.loader import load_protocol

    lab = None
    if started.get("lab") and os.path.exists(started["lab"]):
        try:
            from bt_lab.config.lab import load_lab

            lab = load_lab(started["lab"])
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
        p = _node_path(e)
        if p:
            if e.get("event") in NODE_EVENTS and e.get("node"):
                kinds[p] = str(e["node"])
                names[p] = str(e.get("name") or names.get(p) or p.rsplit("/", 1)[-1])
                continue
            kinds.setdefault(p, str(e.get("skill") or e.get("node") or e.get("kind") or "?"))
            what = [str(e[k]) for k in ("skill", "object", "reagent", "relay", "name", "probe") if e.get(k)]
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


def _tree(run: RunFolder) -> tuple[TreeNode, str]:
    event = run.first("tree")
    if event and isinstance(event.get("nodes"), list) and event["nodes"]:
        root = _tree_from_nodes(event["nodes"])
        if root is not None:
            return root, "tree from the journal"
    root, note = _tree_from_protocol(run)
    if root is not None:
        known = {n.path for n in root.walk()}
        strangers = sorted({p for p in map(_node_path, run.events) if p and p not in known})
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


def _node_path(e: dict) -> str | None:
    if e.get("event") == "check" and e.get("check_id"):
        return str(e["check_id"]).split("#")[0]
    if e.get("path"):
        return str(e["path"])
    if e.get("action_id"):
        return str(e["action_id"]).split("#")[0]
    return None


def node_outcomes(root: TreeNode, run: RunFolder) -> dict[str, Outcome]:
    """Each node's outcome, by tree path: from ``node_finished`` events when the journal has them,
    otherwise derived from the leaves' events and the tree's logic."""
    out = {n.path: Outcome() for n in root.walk()}
    run_status = _run_status(run)[0]
    if run.of(*NODE_EVENTS):
        return _recorded_outcomes(root, run, out, run_status)
    # 1. the leaves' own evidence, last one wins
    failed_action_at: dict[str, float] = {}
    for e in run.events:
        name = e.get("event")
        path = _node_path(e)
        if path is None or path not in out:
            continue
        o = out[path]
        t = run.rel(e.get("time", run.t0))
        if name == "action_started":
            o.attempts += 1
            o.status, o.last = "interrupted", t  # until it finishes: still open when a run is killed
        elif name == "action_finished":
            if e.get("ok"):
                o.status, o.last = "success", t
            else:
                o.status, o.last, o.reason = "failure", t, e.get("reason") or o.reason
                o.failures += 1
                failed_action_at[path] = t
        elif name in ("measurement", "check"):
            o.attempts += 1
            held = name == "measurement" or str(e.get("status")).upper() == "SUCCESS"
            o.status, o.last = ("success" if held else "failure"), t
        elif name == "leaf_failed":
            if failed_action_at.pop(path, None) != t:  # else its action's failure, already counted
                o.attempts += 1
                o.failures += 1
            o.status, o.last, o.reason = "failure", t, e.get("reason")
    # 2. bottom up: composites from their children
    _bottom_up(root, out)
    # 3. top down: what the run's end says
    if out[root.path].status in ("unknown", "incomplete"):
        if run_status == "success":
            out[root.path] = Outcome("success", True, last=out[root.path].last)
        elif run_status == "failed":
            out[root.path].status, out[root.path].inferred = "failure", True
        elif run_status == "aborted":
            out[root.path].status, out[root.path].inferred = "interrupted", True
    if run_status == "failed":
        failing = _failing_path(root, run)
        if failing:
            for node in root.walk():
                if failing == node.path or failing.startswith(node.path + "/"):
                    if out[node.path].status != "failure":
                        out[node.path].status, out[node.path].inferred = "failure", True
    _top_down(root, out)
    return out


def _recorded_outcomes(root: TreeNode, run: RunFolder, out: dict[str, Outcome], run_status: str):
    """Outcomes from the nodes' own ``node_finished`` events (the last one of a path wins; a loop's body
    has one a round) and the conditions' ``check`` events; a node without any record is interrupted if
    it holds an action still open at the end (or at a session's end), else not reached."""
    for e in run.events:
        name = e.get("event")
        if name not in NODE_EVENTS and name != "check":
            continue
        path = _node_path(e)
        if path is None:
            continue
        o = out.setdefault(path, Outcome())
        o.attempts += 1
        o.status = "success" if str(e.get("status")).lower() == "success" else \
            "failure" if str(e.get("status")).lower() == "failure" else "interrupted"
        if o.status == "failure":
            o.failures += 1
            o.reason = e.get("reason") or o.reason
        o.last = run.rel(e.get("time", run.t0))
    open_paths = {str(a["path"] or a["id"].split("#")[0]) for a in _actions(run) if a["ok"] is None}
    holders = {c.path: n for n in root.walk() for c in n.children}
    for node in root.walk():
        o = out[node.path]
        if o.attempts:
            continue
        holder = holders.get(node.path)
        if node.role != "child" and holder is not None:
            # a wait's condition is ticked by the wait and writes no record: the wait ended when it held
            held = out[holder.path].status == "success" and holder.type in ("wait", "repeat")
            o.status, o.inferred = ("success", True) if held else ("unknown", False)
            continue
        below = [n for n in node.walk() if n is not node]
        if node.path in open_paths or any(n.path in open_paths for n in below):
            o.status = "interrupted"
        elif any(out[n.path].attempts for n in below):
            # ran but did not finish: it was running when the run ended
            o.status = "interrupted" if run_status != "success" else "success"
            o.inferred = run_status == "success"
        else:
            o.status = "not reached"
    return out


def _child_last(children: list[TreeNode], out: dict[str, Outcome]) -> TreeNode | None:
    timed = [c for c in children if out[c.path].last is not None]
    return max(timed, key=lambda c: (out[c.path].last, children.index(c))) if timed else None


def _bottom_up(node: TreeNode, out: dict[str, Outcome]) -> None:
    kids = [c for c in node.children if c.role == "child"]
    for c in node.children:
        _bottom_up(c, out)
    if not kids:
        return
    o = out[node.path]
    if o.status != "unknown":  # the node's own events (a wait with a condition) come first
        return
    # in a sequence, a child that has a later sibling with a record succeeded (sequences go on only on success)
    if node.type in ("sequence", "?"):
        seen = False
        for c in reversed(kids):
            if out[c.path].status != "unknown":
                seen = True
            elif seen:
                out[c.path].status, out[c.path].inferred = "success", True
                _top_down(c, out)
    states = [out[c.path].status for c in kids]
    last = _child_last(kids, out)
    o.last = out[last.path].last if last is not None else None
    if node.type == "selector":
        if "success" in states:
            o.status = "success"
        elif all(s == "failure" for s in states):
            o.status = "failure"
        elif last is not None:
            o.status = "incomplete"
    elif node.type == "invert" and len(kids) == 1:
        o.status = {"success": "failure", "failure": "success"}.get(states[0], states[0])
    else:
        if all(s == "success" for s in states):
            o.status = "success"
        elif last is not None and out[last.path].status in ("failure", "interrupted"):
            o.status = out[last.path].status
        elif last is not None:
            o.status = "incomplete"
    if o.status != "unknown":
        o.inferred = True


def _top_down(node: TreeNode, out: dict[str, Outcome]) -> None:
    o = out[node.path]
    kids = [c for c in node.children if c.role == "child"]
    if o.status == "success" and node.type not in ("selector", "invert", "parallel", "?"):
        # a sequence or a decorator that succeeded: every child succeeded (its last round)
        for c in kids:
            if out[c.path].status in ("unknown", "incomplete"):
                out[c.path].status, out[c.path].inferred = "success", True
        if node.type in ("wait", "repeat"):  # they end when their condition holds
            for c in node.children:
                if c.role == "until" and out[c.path].status == "unknown":
                    out[c.path].status, out[c.path].inferred = "success", True
    if o.status in ("failure", "interrupted", "incomplete") and node.type in ("sequence", "?"):
        stop = next((i for i, c in enumerate(kids) if out[c.path].status in ("failure", "interrupted")), None)
        if stop is not None:
            for c in kids[stop + 1:]:
                if out[c.path].status == "unknown":
                    for n in c.walk():
                        if out[n.path].status == "unknown":
                            out[n.path].status = "not reached"
    for c in node.children:
        _top_down(c, out)


def _failing_path(root: TreeNode, run: RunFolder) -> str | None:
    """The node the run failed at: the last ``leaf_failed`` whose reason is in the run's reason (the
    runner writes ``name: reason`` of the deepest failed node), else the deepest node whose name starts
    the run's reason (a decorator's failure, say a timeout, has no ``leaf_failed``)."""
    reason = _run_status(run)[1] or ""
    matching = [e for e in run.of("leaf_failed") if e.get("path") and e.get("reason") and e["reason"] in reason]
    if matching:
        return str(matching[-1]["path"])
    best = None
    for node in root.walk():
        if reason.startswith(node.name + ":") and (best is None or node.path.count("/") > best.count("/")):
            best = node.path
    return best


def _run_status(run: RunFolder) -> tuple[str, str]:
    if run.summary and run.summary.get("status"):
        return str(run.summary["status"]), str(run.summary.get("reason") or "")
    finished = run.last("run_finished")
    if finished:
        return str(finished.get("status")), str(finished.get("reason") or "")
    return "unknown", "the run did not finish: no run_finished event and no summary.json (was it killed?)"


# ---------------------------------------------------------------------------------------------------------
# SVG drawing


def _esc(x) -> str:
    return html.escape("" if x is None else str(x), quote=True)


def _nice_ticks(lo: float, hi: float, n: int = 6) -> list[float]:
    """Round tick values (1, 2, 5 times a power of ten) covering [lo, hi]."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return [0.0, 1.0]
    if hi <= lo:
        hi = lo + (abs(lo) or 1.0)
    raw = (hi - lo) / max(1, n - 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw)
    start = math.floor(lo / step + 1e-9) * step
    ticks = []
    t = start
    while t < hi + step * 0.999:
        ticks.append(round(t, 10))
        t += step
    if len(ticks) < 2:
        ticks.append(round(start + step, 10))
    return ticks


def _fmt(x: float) -> str:
    if x == 0:
        return "0"
    if abs(x) >= 100 or float(x).is_integer():
        return f"{x:.0f}"
    if abs(x) >= 1:
        return f"{x:.1f}".rstrip("0").rstrip(".")
    return f"{x:.3g}"


def _time_unit(span_s: float) -> tuple[str, float]:
    if span_s > 3 * 3600:
        return "h", 3600.0
    if span_s > 600:
        return "min", 60.0
    return "s", 1.0


@dataclass
class _Frame:
    """A plot area in pixels (left, top, right, bottom) and the data ranges mapped onto it."""

    left: float
    top: float
    right: float
    bottom: float
    xlim: tuple[float, float]
    ylim: tuple[float, float]

    def x(self, v: float) -> float:
        lo, hi = self.xlim
        return self.left + (v - lo) / ((hi - lo) or 1.0) * (self.right - self.left)

    def y(self, v: float, ylim: tuple[float, float] | None = None) -> float:
        lo, hi = ylim or self.ylim
        return self.bottom - (v - lo) / ((hi - lo) or 1.0) * (self.bottom - self.top)


def _points(xs, ys) -> str:
    return " ".join(f"{x:.1f},{y:.1f}" for x, y in zip(xs, ys))


def _x_axis(f: _Frame, ticks, label: str) -> list[str]:
    parts = [f'<line class="axis" x1="{f.left}" y1="{f.bottom}" x2="{f.right}" y2="{f.bottom}"/>']
    for t in ticks:
        x = f.x(t)
        parts.append(f'<line class="grid" x1="{x:.1f}" y1="{f.top}" x2="{x:.1f}" y2="{f.bottom}"/>'
                     f'<text class="tick" x="{x:.1f}" y="{f.bottom + 16}" text-anchor="middle">{_fmt(t)}</text>')
    parts.append(f'<text class="axis-label x-label" x="{(f.left + f.right) / 2:.1f}" y="{f.bottom + 36}" '
                 f'text-anchor="middle">{_esc(label)}</text>')
    return parts


def _y_axis(f: _Frame, ticks, label: str, side: str = "left", ylim=None, cls: str = "y-label",
            grid: bool = True) -> list[str]:
    x0 = f.left if side == "left" else f.right
    parts = [f'<line class="axis" x1="{x0}" y1="{f.top}" x2="{x0}" y2="{f.bottom}"/>']
    for t in ticks:
        y = f.y(t, ylim)
        if grid:
            parts.append(f'<line class="grid" x1="{f.left}" y1="{y:.1f}" x2="{f.right}" y2="{y:.1f}"/>')
        tx, anchor = (x0 - 6, "end") if side == "left" else (x0 + 6, "start")
        parts.append(f'<text class="tick" x="{tx}" y="{y + 4:.1f}" text-anchor="{anchor}">{_fmt(t)}</text>')
    cx = f.left - 44 if side == "left" else f.right + 50
    cy = (f.top + f.bottom) / 2
    parts.append(f'<text class="axis-label {cls}" x="{cx}" y="{cy:.1f}" text-anchor="middle" '
                 f'transform="rotate(-90 {cx} {cy:.1f})">{_esc(label)}</text>')
    return parts


def titration_svg(run: RunFolder) -> str | None:
    """pH against the titrant's total volume, dpH/dV on a second axis, inflections marked; None
    without pH readings. Every row of data/titration.csv is a point of the pH curve."""
    rows = run.titration
    if not rows:
        return None
    analysis = _analyse_titration(run)
    titrant = _titrant(run) or "titrant"
    vols = [r["total_dispensed_ml"] for r in rows]
    phs = [r["measured_pH"] for r in rows]
    xt = _nice_ticks(min(0.0, min(vols)), max(vols))
    yt = _nice_ticks(min(phs), max(phs))
    w, h = 820, 440
    f = _Frame(70, 20, w - 80, h - 60, (xt[0], xt[-1]), (yt[0], yt[-1]))
    parts = [f'<svg class="plot titration-plot" viewBox="0 0 {w} {h}" width="{w}" height="{h}" role="img" '
             f'aria-label="titration curve">']
    parts += _x_axis(f, xt, f"Total {titrant} dispensed (mL)")
    parts += _y_axis(f, yt, "pH")
    deriv = analysis["derivative"]
    if deriv is not None:
        dt = _nice_ticks(min(0.0, float(deriv.min())), float(deriv.max()))
        dlim = (dt[0], dt[-1])
        parts += _y_axis(f, dt, "dpH/dV (pH/mL)", side="right", ylim=dlim, cls="y2-label", grid=False)
        v = analysis["volumes_ml"]
        parts.append(f'<polyline class="series derivative" data-points="{len(v)}" fill="none" '
                     f'points="{_points([f.x(a) for a in v], [f.y(b, dlim) for b in deriv])}"/>')
    parts.append(f'<polyline class="series ph-curve" data-points="{len(rows)}" fill="none" '
                 f'points="{_points([f.x(a) for a in vols], [f.y(b) for b in phs])}"/>')
    for a, b in zip(vols, phs):
        parts.append(f'<circle class="ph-point" cx="{f.x(a):.1f}" cy="{f.y(b):.1f}" r="2.2"/>')
    for k, inf in enumerate(analysis["inflections"]):
        x, y = f.x(inf.volume_ml), f.y(inf.ph)
        label = f"pH {inf.ph:.2f} at {inf.volume_ml:.1f} mL"
        ly = y - 12 if y - 12 > f.top + 10 else y + 20
        anchor = "start" if x < (f.left + f.right) / 2 else "end"
        dx = 8 if anchor == "start" else -8
        parts.append(f'<g class="inflection" data-volume-ml="{inf.volume_ml:.3f}" data-ph="{inf.ph:.3f}">'
                     f'<line class="inflection-line" x1="{x:.1f}" y1="{f.top}" x2="{x:.1f}" y2="{f.bottom}"/>'
                     f'<circle cx="{x:.1f}" cy="{y:.1f}" r="6"/>'
                     f'<text x="{x + dx:.1f}" y="{ly:.1f}" text-anchor="{anchor}">'
                     f'inflection {k + 1}: {_esc(label)}</text>'
                     f'<title>{_esc(label)}, dpH/dV {inf.slope_ph_per_ml:.3g} pH/mL</title></g>')
    lx = (f.left + f.right) / 2 - 40  # top middle: a titration curve leaves it empty
    parts.append(f'<g class="legend"><line class="series ph-curve" x1="{lx}" y1="{f.top + 12}" x2="{lx + 24}" '
                 f'y2="{f.top + 12}"/><text x="{lx + 30}" y="{f.top + 16}">pH</text>'
                 + (f'<line class="series derivative" x1="{lx}" y1="{f.top + 30}" x2="{lx + 24}" y2="{f.top + 30}"/>'
                    f'<text x="{lx + 30}" y="{f.top + 34}">dpH/dV</text>' if deriv is not None else "")
                 + '</g>')
    parts.append("</svg>")
    return "".join(parts)


def colour_svg(run: RunFolder) -> str | None:
    """Delta E against time, a series per vial; None without colour measurements."""
    series = _colour_series(run)
    if not series:
        return None
    times = [t for pts in series.values() for t, _ in pts]
    des = [d for pts in series.values() for _, d in pts]
    unit, scale = _time_unit(max(times) - min(0.0, min(times)))
    xt = _nice_ticks(min(0.0, min(times)) / scale, max(max(times) / scale, 1e-9))
    yt = _nice_ticks(0.0, max(max(des), 1.0))
    w, h = 820, 340
    f = _Frame(70, 20, w - 150, h - 60, (xt[0], xt[-1]), (yt[0], yt[-1]))
    parts = [f'<svg class="plot colour-plot" viewBox="0 0 {w} {h}" width="{w}" height="{h}" role="img" '
             f'aria-label="colour change">']
    parts += _x_axis(f, xt, f"Time since the start ({unit})")
    parts += _y_axis(f, yt, "ΔE (CIE76)")
    for k, (vial, pts) in enumerate(sorted(series.items())):
        colour = SERIES_COLOURS[k % len(SERIES_COLOURS)]
        xs = [f.x(t / scale) for t, _ in pts]
        ys = [f.y(d) for _, d in pts]
        parts.append(f'<polyline class="series delta-e" data-vial="{_esc(vial)}" data-points="{len(pts)}" '
                     f'fill="none" stroke="{colour}" points="{_points(xs, ys)}"/>')
        for (t, d), x, y in zip(pts, xs, ys):
            parts.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="3.5" fill="{colour}">'
                         f'<title>{_esc(vial)}: ΔE {d:.2f} at {t / scale:.2f} {unit}</title></circle>')
        ly = f.top + 14 + 18 * k
        parts.append(f'<g class="legend"><line x1="{f.right + 14}" y1="{ly}" x2="{f.right + 36}" y2="{ly}" '
                     f'stroke="{colour}" stroke-width="2.5"/><text x="{f.right + 42}" y="{ly + 4}">'
                     f'{_esc(vial)}</text></g>')
    parts.append("</svg>")
    return "".join(parts)


def timeline_svg(run: RunFolder) -> str | None:
    """The actions as bars on the run clock, a lane per kind; failed actions red, unfinished ones dashed
    up to the end of the run; pH readings as ticks; leaf failures as red marks. None without actions."""
    actions = _actions(run)
    readings = [run.rel(e.get("time", run.t0)) for e in run.of("measurement")]
    failures = [(run.rel(e.get("time", run.t0)), e) for e in run.of("leaf_failed")]
    if not actions and not readings and not failures:
        return None
    end = max([run.rel(run.t_end)] + [a["end"] or a["start"] for a in actions] + [1e-9])
    unit, scale = _time_unit(end)
    kinds = list(ACTION_KINDS) + sorted({str(a["kind"]) for a in actions} - set(ACTION_KINDS))
    lanes = kinds + (["measurement"] if readings else [])
    lane_h = 26
    w = 980
    h = 30 + lane_h * len(lanes) + 50
    xt = _nice_ticks(0.0, end / scale)
    f = _Frame(100, 20, w - 20, 20 + lane_h * len(lanes), (xt[0], xt[-1]), (0, 1))
    parts = [f'<svg class="plot timeline" viewBox="0 0 {w} {h}" width="{w}" height="{h}" role="img" '
             f'aria-label="timeline">']
    parts += _x_axis(f, xt, f"Run clock ({unit})")
    for i, lane in enumerate(lanes):
        y = f.top + i * lane_h
        parts.append(f'<text class="lane" x="{f.left - 8}" y="{y + lane_h / 2 + 4:.1f}" text-anchor="end">'
                     f'{_esc(lane)}</text><line class="lane-line" x1="{f.left}" y1="{y + lane_h}" x2="{f.right}" '
                     f'y2="{y + lane_h}"/>')
    for a in actions:
        lane = kinds.index(str(a["kind"]))
        y = f.top + lane * lane_h + 4
        x0 = f.x(a["start"] / scale)
        x1 = f.x((a["end"] if a["end"] is not None else a["cut"]) / scale)
        state = "unfinished" if a["ok"] is None else "ok" if a["ok"] else "failed"
        fin = a["finished"] or {}
        detail = ", ".join(f"{k} {fin.get(k) if k in fin else (a['started'] or {}).get(k)}"
                           for k in ("skill", "object", "reagent", "relay", "on", "name", "vial")
                           if k in fin or k in (a["started"] or {}))
        dur = "" if a["end"] is None else f", {a['end'] - a['start']:.1f} s"
        why = f" - {fin.get('reason')}" if fin.get("reason") else ""
        tip = f"{a['id']} ({a['kind']}{': ' + detail if detail else ''}) at {a['start']:.1f} s{dur}{why}"
        cls = f"bar bar-{_esc(a['kind'])} {state}" if a["ok"] is not None else f"pending bar-{_esc(a['kind'])}"
        colour = KIND_COLOURS.get(str(a["kind"]), "#888")
        parts.append(f'<rect class="{cls}" data-action-id="{_esc(a["id"])}" x="{x0:.1f}" y="{y:.1f}" '
                     f'width="{max(2.0, x1 - x0):.1f}" height="{lane_h - 8}" fill="{colour}"><title>{_esc(tip)}'
                     f'</title></rect>')
    if readings:
        y = f.top + lanes.index("measurement") * lane_h
        for t in readings:
            x = f.x(t / scale)
            parts.append(f'<line class="reading" x1="{x:.1f}" y1="{y + 6}" x2="{x:.1f}" y2="{y + lane_h - 6}"/>')
    for t, e in failures:
        x = f.x(t / scale)
        parts.append(f'<g class="failure-mark"><line x1="{x:.1f}" y1="{f.top}" x2="{x:.1f}" y2="{f.bottom}"/>'
                     f'<path d="M{x - 6:.1f},{f.top - 2} L{x + 6:.1f},{f.top - 2} L{x:.1f},{f.top + 8} Z"/>'
                     f'<title>{_esc(e.get("path"))} failed at {t:.1f} s: {_esc(e.get("reason"))}</title></g>')
    parts.append("</svg>")
    return "".join(parts)


# ---------------------------------------------------------------------------------------------------------
# Images


def thumbnail_data_uri(path: Path, width: int = THUMB_WIDTH_PX) -> str | None:
    """The image at ``path`` downscaled to ``width`` px wide (aspect kept), as a PNG data URI; None if it
    cannot be read."""
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        return None
    h, w = image.shape[:2]
    if w > width:
        image = cv2.resize(image, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)
    ok, png = cv2.imencode(".png", image)
    if not ok:
        return None
    return "data:image/png;base64," + base64.b64encode(png.tobytes()).decode("ascii")


def _thin(items: list, most: int) -> list:
    if len(items) <= most:
        return items
    keep = sorted({round(i * (len(items) - 1) / (most - 1)) for i in range(most)})
    return [items[i] for i in keep]


def _images_html(run: RunFolder) -> str:
    images = _images(run)
    if not images:
        return ""
    shown = _thin(sorted(images, key=lambda im: im["time_s"]), MAX_THUMBNAILS)
    unit, scale = _time_unit(max(im["time_s"] for im in images))
    groups: dict[str, list[dict]] = {}
    for im in shown:
        groups.setdefault(im["vial"] or im["name"] or "images", []).append(im)
    out = []
    if len(shown) < len(images):
        out.append(f'<p class="note">{len(shown)} of {len(images)} images shown, evenly spread in time.</p>')
    for key, ims in sorted(groups.items()):
        figs = []
        for im in ims:
            uri = thumbnail_data_uri(run.folder / im["file"])
            when = f"{im['time_s'] / scale:.2f} {unit}"
            de = f", ΔE {im['delta_e']:.2f}" if im["delta_e"] is not None else ""
            body = (f'<img src="{uri}" alt="{_esc(key)} at {when}" width="{THUMB_WIDTH_PX}">' if uri
                    else '<div class="missing">image missing</div>')
            figs.append(f'<figure class="thumb" data-time-s="{im["time_s"]:.1f}">{body}<figcaption>'
                        f'{_esc(when)}{_esc(de)}<br><span class="file">{_esc(im["file"])}</span></figcaption></figure>')
        out.append(f'<div class="vial-images"><h3>{_esc(key)}</h3><div class="thumbs">{"".join(figs)}</div></div>')
    return "".join(out)


# ---------------------------------------------------------------------------------------------------------
# The page

CSS = """
body{font:14px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0 auto;max-width:1040px;
padding:16px 24px;color:#222}
h1{font-size:22px;margin:8px 0}h2{font-size:18px;border-bottom:1px solid #ddd;padding-bottom:4px;margin-top:28px}
h3{font-size:15px;margin:12px 0 6px}
table{border-collapse:collapse}td,th{padding:3px 8px;border-bottom:1px solid #eee;text-align:left;vertical-align:top}
.status{display:inline-block;padding:2px 10px;border-radius:10px;color:#fff;font-weight:600}
.status.success{background:#2e7d32}.status.failed{background:#c62828}.status.aborted{background:#ef6c00}
.status.unknown{background:#757575}
.reason{color:#b71c1c}.note{color:#666;font-size:12px}
ul.tree,ul.tree ul{list-style:none;padding-left:18px;margin:0}ul.tree{padding-left:0}
.node{white-space:nowrap}.node .type{color:#777;font-size:12px}.node .path{color:#999;font-size:11px}
.node .why{color:#b71c1c;white-space:normal}
.node .icon{display:inline-block;width:16px;text-align:center;font-weight:700}
.node.success .icon{color:#2e7d32}.node.failure .icon{color:#c62828}.node.interrupted .icon{color:#ef6c00}
.node.incomplete .icon{color:#ef6c00}.node.not-reached,.node.unknown{color:#999}
.node.inferred .icon{opacity:.55}.node.condition{font-style:italic}
svg.plot{display:block;margin:8px 0;max-width:100%;height:auto;font-size:11px}
svg .axis{stroke:#333}svg .grid{stroke:#eee}svg .tick{fill:#444}svg .axis-label{fill:#222;font-size:13px}
svg .series{stroke-width:2}svg .ph-curve{stroke:#1f4e79}svg .ph-point{fill:#1f4e79}
svg .derivative{stroke:#d62728;stroke-dasharray:5 3}
svg .inflection line{stroke:#555;stroke-dasharray:3 3}svg .inflection circle{fill:none;stroke:#000;stroke-width:2}
svg .inflection text{font-size:12px;font-weight:600}
svg .bar.failed{stroke:#c62828;stroke-width:2;fill:#ef9a9a}svg .pending{opacity:.5;stroke:#333;stroke-dasharray:3 2}
svg .lane{fill:#333;font-size:12px}svg .lane-line{stroke:#f0f0f0}svg .reading{stroke:#1f4e79}
svg .failure-mark line{stroke:#c62828;stroke-dasharray:2 2}svg .failure-mark path{fill:#c62828}
.thumbs{display:flex;flex-wrap:wrap;gap:10px}figure.thumb{margin:0;font-size:12px;text-align:center}
figure.thumb img{display:block;border:1px solid #ccc}.file{color:#999;font-size:10px}
#log td{font:12px/1.3 ui-monospace,Menlo,Consolas,monospace}#log td.fields{white-space:normal;word-break:break-word}
#log tr.bad td{color:#c62828}
"""

JS = """
document.getElementById('log-filter').addEventListener('change', function () {
  var v = this.value;
  document.querySelectorAll('#log tbody tr').forEach(function (r) {
    r.style.display = (!v || r.getAttribute('data-filter').split(' ').indexOf(v) >= 0) ? '' : 'none';
  });
});
"""

_ICONS = {"success": "✓", "failure": "✗", "interrupted": "■", "incomplete": "…", "not reached": "·",
          "unknown": "?"}


def _hms(t: float) -> str:
    sign = "-" if t < 0 else ""
    t = abs(t)
    return f"{sign}{int(t // 3600)}:{int(t % 3600 // 60):02d}:{t % 60:04.1f}"


def _tree_html(root: TreeNode, outcomes: dict[str, Outcome]) -> str:
    def item(node: TreeNode) -> str:
        o = outcomes.get(node.path, Outcome())
        cls = ["node", o.status.replace(" ", "-")] + (["inferred"] if o.inferred else []) + \
              (["condition"] if node.role != "child" else [])
        label = f"{node.role}: " if node.role != "child" else ""
        counts = ""
        if node.role != "child" and o.attempts:
            counts = f' <span class="type">({o.attempts} check{"s" if o.attempts != 1 else ""})</span>'
        elif o.attempts > 1 or o.failures:
            counts = (f' <span class="type">({o.attempts} run{"s" if o.attempts != 1 else ""}'
                      + (f", {o.failures} failed" if o.failures else "") + ")</span>")
        why = (f' <span class="why">{_esc(o.reason)}</span>' if o.status == "failure" and o.reason
               and node.role == "child" else "")
        title = o.status + (" (inferred from the tree)" if o.inferred else "")
        line = (f'<span class="{" ".join(cls)}" data-path="{_esc(node.path)}" data-status="{_esc(o.status)}" '
                f'title="{_esc(title)}"><span class="icon">{_ICONS.get(o.status, "?")}</span> {_esc(label)}'
                f'{_esc(node.name)} <span class="type">[{_esc(node.type)}]</span> '
                f'<span class="path">{_esc(node.path)}</span>{counts}{why}</span>')
        kids = "".join(item(c) for c in node.children)
        return f"<li>{line}{'<ul>' + kids + '</ul>' if kids else ''}</li>"

    return f'<ul class="tree">{item(root)}</ul>'


_LOG_SKIP = {"time", "event", "q_end", "nodes"}


def _fields_text(e: dict) -> str:
    parts = []
    for k, v in e.items():
        if k in _LOG_SKIP:
            continue
        if k == "events" and isinstance(v, list):
            v = f"{len(v)} gripper events"
        text = v if isinstance(v, str) else json.dumps(v, default=str)
        if isinstance(v, float):
            text = f"{v:.6g}"
        if len(text) > 160:
            text = text[:157] + "..."
        parts.append(f"{k}={text}")
    if "nodes" in e and isinstance(e["nodes"], list):
        parts.append(f"nodes={len(e['nodes'])}")
    return "  ".join(parts)


def _log_html(run: RunFolder) -> str:
    names = sorted({str(e.get("event")) for e in run.events})
    kinds = sorted({str(e.get("kind")) for e in run.events if e.get("event", "").startswith("action_")})
    options = ['<option value="">all events</option>'] + \
              [f'<option value="{_esc(n)}">{_esc(n)}</option>' for n in names] + \
              [f'<option value="kind:{_esc(k)}">actions: {_esc(k)}</option>' for k in kinds]
    rows = []
    for e in run.events:
        name = str(e.get("event"))
        kind = e.get("kind")
        tags = [name] + ([f"kind:{kind}"] if kind is not None and name.startswith("action_") else [])
        bad = name in ("leaf_failed", "error", "cancel_failed", "camera_drift") or e.get("ok") is False
        t = _float(e.get("time"))
        rows.append(f'<tr data-filter="{_esc(" ".join(tags))}"{" class=bad" if bad else ""}>'
                    f'<td>{_hms(run.rel(t)) if t is not None else ""}</td><td>{_esc(name)}</td>'
                    f'<td>{_esc(kind if kind is not None else "")}</td>'
                    f'<td class="fields">{_esc(_fields_text(e))}</td></tr>')
    torn = (f'<p class="note">{run.torn_lines} journal line(s) could not be read (a torn last line is what a '
            f'killed run leaves) and are not shown.</p>' if run.torn_lines else "")
    return (f'<p><label>Show <select id="log-filter">{"".join(options)}</select></label> '
            f'<span class="note">{len(run.events)} events</span></p>{torn}'
            f'<table id="log"><thead><tr><th>time</th><th>event</th><th>kind</th><th>fields</th></tr></thead>'
            f'<tbody>{"".join(rows)}</tbody></table>')


def _header_html(run: RunFolder, results: dict) -> str:
    status, reason = _run_status(run)
    started = run.first("run_started") or {}
    summary = run.summary or {}
    protocol = summary.get("protocol") or started.get("protocol") or run.folder.name
    durations = summary.get("durations") or {}
    rows = [("protocol file", started.get("protocol")), ("lab", started.get("lab")),
            ("backend", started.get("backend")),
            ("clock", started.get("clock") + (f" x{started['speed']:g}" if started.get("speed") else "")
             if started.get("clock") else None)]
    run_clock = durations.get("run_clock_s", run.rel(run.t_end))
    rows.append(("duration (run clock)", f"{_hms(float(run_clock))} ({float(run_clock):.1f} s)"))
    if summary.get("sessions", 1) > 1:
        rows.append(("sessions", f"{summary['sessions']} (resumed); this session "
                                 f"{float(durations.get('this_session_clock_s', 0.0)):.1f} s of run clock"))
    if durations.get("wall_s") is not None:
        rows.append(("duration (wall)", f"{float(durations['wall_s']):.1f} s"))
    if summary.get("ticks") is not None:
        rows.append(("ticks", summary["ticks"]))
    safe = run.last("safe_state")
    rows.append(("bench made safe", "; ".join(map(str, safe.get("made_safe") or [])) if safe
                 else "no safe_state event in the journal"))
    if run.summary is None:
        rows.append(("summary.json", "missing: the run did not finish writing (killed?)"))
    head = "".join(f"<tr><th>{_esc(k)}</th><td>{_esc(v)}</td></tr>" for k, v in rows if v is not None)
    res = []
    for p in results.get("inflection_points") or []:
        res.append(f"inflection at {p['volume_ml']:.2f} mL, pH {p['pH']:.2f}")
    if results.get("final_pH") is not None:
        res.append(f"final pH {results['final_pH']:.2f}")
    if results.get("final_temperature_C") is not None:
        res.append(f"final temperature {results['final_temperature_C']:.1f} °C")
    for reagent, ml in (results.get("dispensed_ml") or {}).items():
        res.append(f"{reagent}: {ml:.1f} mL in {results['doses'].get(reagent, 0)} dose(s)")
    for key, im in (results.get("images") or {}).items():
        de = f", final ΔE {im['final_delta_e']:.2f}" if im.get("final_delta_e") is not None else ""
        res.append(f"{key}: {im['count']} image(s){de}")
    m = results.get("motions") or {}
    if m:
        res.append(f"{m['finished']} motion(s) ({m['time_s']:.1f} s)" + (f", {m['failed']} failed" if m["failed"]
                                                                            else ""))
    for sp in results.get("spills") or []:
        res.append(f"SPILL at {sp['time_s']:.1f} s in {sp['path']}: {sp['volume_ml'] or 0:.1f} mL, "
                   f"{sp['reason']} ({sp['source']})")
    if results.get("failures"):
        last = results["failures"][-1]
        res.append(f"{len(results['failures'])} leaf failure(s); the last at {last['time_s']:.1f} s in {last['path']}")
    if results.get("error"):
        res.append(f"results could not be computed: {results['error']}")
    results_html = "".join(f"<li>{_esc(r)}</li>" for r in res) or "<li>none</li>"
    return (f'<h1>{_esc(protocol)} <span class="status {_esc(status)}">{_esc(status)}</span></h1>'
            + (f'<p class="reason">{_esc(reason)}</p>' if reason else "")
            + f'<table class="run">{head}</table><h3>Results</h3><ul class="results">{results_html}</ul>')


def render_report(folder) -> str:
    """The report page of a run folder, as HTML text. Raises ``NotARunFolder``."""
    run = read_run(folder)
    results = summarise_results(folder)
    root, tree_note = _tree(run)
    outcomes = node_outcomes(root, run)
    inferred = any(o.inferred for o in outcomes.values())
    sections = [_header_html(run, results)]
    sections.append('<h2 id="tree">Tree</h2><p class="note">' + _esc(tree_note)
                    + (". Faded marks are inferred from the tree's logic (a sequence goes on only after its "
                       "child succeeded), not recorded by the node itself." if inferred else "") + "</p>"
                    + _tree_html(root, outcomes))
    timeline = timeline_svg(run)
    legend = " ".join(f'<span style="color:{c}">■</span> {k}' for k, c in KIND_COLOURS.items())
    sections.append('<h2 id="timeline">Timeline</h2>' + (
        f'<p class="note">{legend}; failed actions outlined in red, unfinished ones faded; red marks: leaf '
        f'failures.</p>{timeline}' if timeline else "<p>No actions were recorded.</p>"))
    titration = titration_svg(run)
    if titration:
        n_inf = len(results.get("inflection_points") or [])
        sections.append('<h2 id="titration">Titration</h2>'
                        f'<p class="note">{len(run.titration)} pH readings (data/titration.csv); the first '
                        f'derivative dpH/dV on the right axis; {n_inf} inflection point(s) found from this curve '
                        f'(maxima of dpH/dV).</p>' + titration)
    else:
        sections.append('<h2 id="titration">Titration</h2><p>No pH readings in this run.</p>')
    colour = colour_svg(run)
    images = _images_html(run)
    if colour or images:
        sections.append('<h2 id="colour">Colour</h2>' + (colour or "<p>No colour measurements.</p>") + images)
    sections.append('<h2 id="log-section">Device log</h2>' + _log_html(run))
    title = (run.summary or {}).get("protocol") or run.folder.name
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
            f"<title>{_esc(title)} - bt-lab run report</title><style>{CSS}</style></head><body>"
            + "".join(sections) + f"<script>{JS}</script></body></html>\n")


def write_report(folder) -> Path:
    """Write ``folder/report.html`` (replacing it atomically) and return its path. Raises ``NotARunFolder``."""
    folder = Path(folder)
    text = render_report(folder)
    path = folder / "report.html"
    tmp = folder / "report.html.tmp"
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
    return path


def main_report(argv=None, stdout=None, stderr=None) -> int:
    """``bt-lab report DIR``: (re)write a run folder's report. 0 when written; 2 when DIR is not a run
    folder or the arguments are wrong (a message on stderr, no traceback)."""
    stdout = stdout or sys.stdout
    stderr = stderr or sys.stderr
    ap = argparse.ArgumentParser(prog="bt-lab report", description="(Re)write a run folder's report.html.")
    ap.add_argument("folder", metavar="DIR", help="a run folder (it holds journal.jsonl)")
    try:
        args = ap.parse_args(list(sys.argv[1:] if argv is None else argv))
    except SystemExit as exc:
        return 0 if exc.code in (0, None) else 2
    try:
        path = write_report(args.folder)
    except NotARunFolder as exc:
        print(f"bt-lab report: {exc}", file=stderr)
        return 2
    except OSError as exc:
        print(f"bt-lab report: {args.folder}: {exc.strerror or exc}", file=stderr)
        return 2
    print(f"report -> {path}", file=stdout)
    return 0
