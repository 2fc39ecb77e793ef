"""A run's results from its folder's own files: the titration (its curve and inflection points), the
volumes dispensed (``tree.ledger``, the one function every total comes from), the images, the actions,
the relays' on/off spans, the temperature readings, the failures and spills.

``summarise_results(folder)`` gives ``summary.json``'s ``results`` (plain JSON values; never raises on a
torn or malformed file). Times are seconds of the run's clock since ``run_started``; volumes mL; delta E
CIEDE2000 (``drivers.colour.delta_e``) against the vial's first image.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bt_lab.drivers.titration import find_inflections, ph_first_derivative
from bt_lab.tree.ledger import dispensed as ledger_dispensed

from .. import events as ev
from .reading import SESSION_EVENTS, NotARunFolder, RunFolder, as_float, read_run

__all__ = ["summarise_results", "titration_curve", "actions", "images", "colour_series", "relay_spans",
           "temperature_series", "titrant", "analyse_titration", "run_status"]

_float = as_float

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


def titrant(run: RunFolder) -> str | None:
    """The reagent dispensed last before the pH readings (the one the journal's titration column counts)."""
    named = [e.get("titrant") for e in run.of(ev.Measurement) if e.get("kind") == "ph" and e.get("titrant")]
    if named:
        return named[-1]
    counts: dict[str, int] = {}
    last = None
    for e in run.events:
        if isinstance(e, ev.ActionFinished) and e.get("kind") == "dispense" and e.get("ok"):
            last = e.get("reagent")
        elif isinstance(e, ev.Measurement) and e.get("kind") == "ph" and last:
            counts[last] = counts.get(last, 0) + 1
    return max(counts, key=lambda reagent: counts[reagent]) if counts else None


def analyse_titration(run: RunFolder) -> dict:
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


def images(run: RunFolder) -> list[dict]:
    """Every stored image: ``time_s`` (since the start), ``file`` (relative), ``name``, ``vial``, ``delta_e``,
    ``lab`` (the vial's colour, CIELAB L*, a*, b*; None when the image event has none)."""
    out = []
    for e in run.of(ev.ActionFinished):
        if e.get("kind") != "image" or not e.get("ok") or not e.get("file"):
            continue
        lab = tuple(_float(e.get(k)) for k in ("L", "a", "b"))
        out.append({"time_s": run.rel(e.get("time", run.t0)), "file": str(e.get("file")), "name": e.get("name"),
                    "vial": e.get("vial"), "delta_e": _float(e.get("delta_e")),
                    "lab": None if None in lab else lab})
    return out


def colour_series(run: RunFolder) -> dict[str, list[tuple[float, float]]]:
    """Delta E over time (s since the start) per vial: from data/colour.csv, else from the image events."""
    series: dict[str, list[tuple[float, float]]] = {}
    if run.colour:
        for row in run.colour:
            series.setdefault(row["vial"], []).append((run.rel(row["time_s"]), row["delta_e"]))
    else:
        for im in images(run):
            if im["vial"] is not None and im["delta_e"] is not None:
                series.setdefault(im["vial"], []).append((im["time_s"], im["delta_e"]))
    return series


def actions(run: RunFolder) -> list[dict]:
    """Actions paired start to finish by ``action_id`` within a session: ``start``/``end`` (s since the
    start; ``end`` is None when unfinished, and then ``cut`` is where its session, or the journal, ended),
    ``kind``, ``ok`` (None when unfinished), ``id``, and the ``started``/``finished`` events."""
    open_: dict[str, list[dict]] = {}
    out: list[dict] = []
    for e in run.events:
        t = run.rel(e.get("time"))
        if isinstance(e, SESSION_EVENTS):  # what a killed session left open ended there; a resume starts afresh
            for items in open_.values():
                for item in items:
                    item["cut"] = t
            open_.clear()
            continue
        if isinstance(e, ev.InterruptedMarkedDone):  # the operator said a killed action had finished
            for item in open_.pop(str(e.action_id), []):
                item.update(end=item["start"], ok=True, marked_done=True,
                            finished=dict(item["started"].to_json() if item["started"] else {}, event=e.EVENT,
                                          ok=True))
            continue
        if not isinstance(e, (ev.ActionStarted, ev.ActionFinished)):
            continue
        aid = str(e.action_id)
        if isinstance(e, ev.ActionStarted):
            item = {"id": aid, "kind": e.kind, "start": t, "end": None, "ok": None, "path": e.get("path"),
                    "started": e, "finished": None}
            open_.setdefault(aid, []).append(item)
            out.append(item)
        else:
            pending = open_.get(aid)
            if pending:
                item = pending.pop(0)
            else:  # a finish without its start (a journal that starts mid-run)
                item = {"id": aid, "kind": e.kind, "start": t, "end": None, "path": e.get("path"),
                        "started": None}
                out.append(item)
            item.update(end=t, ok=bool(e.ok), finished=e)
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
    analysis = analyse_titration(run)
    results["inflection_points"] = [{"volume_ml": _r(i.volume_ml), "pH": _r(i.ph)} for i in analysis["inflections"]]
    if run.titration:
        phs = [row["measured_pH"] for row in run.titration]
        results["titration"] = {"titrant": titrant(run), "readings": len(run.titration),
                                "titrant_ml": _r(run.titration[-1]["total_dispensed_ml"]),
                                "initial_pH": _r(phs[0]), "final_pH": _r(phs[-1])}
    else:
        results["titration"] = None
    ph_readings = [e for e in run.of(ev.Measurement) if e.get("kind") == "ph"]
    temps = [e for e in run.of(ev.Measurement) if e.get("kind") == "temperature"]
    final_ph = _float(ph_readings[-1].get("value")) if ph_readings else (
        run.titration[-1]["measured_pH"] if run.titration else None)
    results["final_pH"] = _r(final_ph)
    results["final_temperature_C"] = _r(_float(temps[-1].get("value"))) if temps else None
    totals, doses = _dispensed(run)
    results["dispensed_ml"] = {k: _r(v) for k, v in sorted(totals.items())}
    results["doses"] = dict(sorted(doses.items()))
    per_key: dict[str, dict] = {}
    for im in images(run):
        key = im["vial"] or im["name"] or "image"
        entry = per_key.setdefault(key, {"count": 0, "final_delta_e": None, "files": []})
        entry["count"] += 1
        entry["files"].append(im["file"])
        if im["delta_e"] is not None:
            entry["final_delta_e"] = _r(im["delta_e"])
    for vial, points in colour_series(run).items():  # data/colour.csv has the last word on delta E
        if points:
            per_key.setdefault(vial, {"count": 0, "final_delta_e": None, "files": []})["final_delta_e"] = \
                _r(points[-1][1])
    results["images"] = per_key
    acts = actions(run)
    by_kind: dict[str, dict] = {}
    for a in acts:
        entry = by_kind.setdefault(str(a["kind"]), {"finished": 0, "failed": 0, "unfinished": 0})
        entry["unfinished" if a["ok"] is None else "finished" if a["ok"] else "failed"] += 1
    results["actions"] = by_kind
    motions = [a for a in acts if a["kind"] == "motion"]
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
                            "reason": e.get("reason")} for e in run.of(ev.LeafFailed)]
    results["spills"] = [{"time_s": _r(run.rel(e.get("time", run.t0)), 2), "path": e.get("path"),
                          "source": e.get("source"), "reason": e.get("reason"),
                          "volume_ml": _r(_float(e.get("volume_ml")))} for e in run.of(ev.Spill)]
    results["journal"] = {"events": len(run.events), "torn_lines": run.torn_lines, "bad_rows": run.bad_rows}
    return results

def run_status(run: RunFolder) -> tuple[str, str]:
    if run.summary and run.summary.get("status"):
        return str(run.summary["status"]), str(run.summary.get("reason") or "")
    finished = run.last(ev.RunFinished)
    if finished:
        return str(finished.get("status")), str(finished.get("reason") or "")
    return "unknown", "the run did not finish: no run_finished event and no summary.json (was it killed?)"




def relay_spans(run: RunFolder) -> dict[str, list[dict]]:
    """Each relay's "on" spans, by relay name: ``start``/``end`` (s since the start) and ``path`` of the
    node that switched it on. A relay switched on by a finished ``relay`` action stays on until one
    switches it off; one still on when the journal (or its session) ends is cut there, ``open`` True (the
    bench's safe state, or the firmware's watchdog, switched it off)."""
    spans: dict[str, list[dict]] = {}
    on: dict[str, dict] = {}

    def close(name: str, t: float, open_: bool = False) -> None:
        span = on.pop(name, None)
        if span is not None:
            span.update(end=max(t, span["start"]), open=open_)

    for e in run.events:
        t = run.rel(e.get("time"))
        if isinstance(e, SESSION_EVENTS):
            for relay in list(on):
                close(relay, t, True)
            continue
        if not isinstance(e, ev.ActionFinished) or e.kind != "relay" or not e.ok or not e.relay:
            continue
        relay = str(e.relay)
        if e.on:
            if relay not in on:
                on[relay] = {"start": t, "end": None, "path": e.get("path"), "open": False}
                spans.setdefault(relay, []).append(on[relay])
        else:
            spans.setdefault(relay, [])
            close(relay, t)
    for relay in list(on):
        close(relay, run.rel(run.t_end), True)
    return spans


def temperature_series(run: RunFolder) -> dict[str, list[tuple[float, float]]]:
    """Temperature readings (s since the start, degC) per probe, from the ``measurement`` events."""
    series: dict[str, list[tuple[float, float]]] = {}
    for e in run.of(ev.Measurement):
        if e.get("kind") != "temperature":
            continue
        value = _float(e.get("value"))
        if value is not None:
            series.setdefault(str(e.get("probe") or "temperature"), []).append((run.rel(e.get("time")), value))
    return series
