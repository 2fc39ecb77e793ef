"""The report's plots, drawn with matplotlib (Agg's SVG canvas) as inline SVG.

Each function takes a ``RunFolder`` (and what it needs of the tree) and returns an ``<svg class="plot
NAME" ...>`` element ready to sit in the page, or None when the run has nothing to plot. matplotlib is
imported here only, when a plot is drawn (``bt-lab validate`` never pays for it). Text stays text
(``svg.fonttype: none``: the browser's own sans-serif, no font file), paths are not simplified (every
reading is a vertex), and the page needs nothing from the network: the only references in an SVG are
to its own ``<defs>`` (``url(#...)``, ``href="#..."``).

Artists a reader (or a test) may want to find carry a ``gid``, written as the ``id`` of their ``<g>``:
``ph-curve``, ``derivative``, ``inflection-K`` and ``inflection-line-K`` (titration);
``temperature-PROBE`` (temperature); ``delta-e-VIAL`` (colour); ``bar-KIND-STATE-N`` (an action; STATE
``ok``, ``failed`` or ``pending``), ``relay-on-RELAY-N`` (a relay's on span), ``step-N`` (a top-level
step), ``readings`` and ``failure-N`` (timeline). Tooltips are SVG ``<title>`` elements in those groups.
"""

from __future__ import annotations

import html
import io
import re
from typing import Any

from .. import events as ev
from .reading import RunFolder
from .summary import (
    actions,
    analyse_titration,
    colour_series,
    relay_spans,
    temperature_series,
    titrant,
)

__all__ = ["titration_svg", "colour_svg", "temperature_svg", "timeline_svg", "time_unit", "KIND_COLOURS",
           "DELTA_E_LABEL"]

#: action kinds of the timeline, top to bottom, and their colours
ACTION_KINDS = ("motion", "dispense", "relay", "image")
KIND_COLOURS = {"motion": "#4e79a7", "dispense": "#59a14f", "relay": "#f28e2b", "image": "#b07aa1"}
SERIES_COLOURS = ("#4e79a7", "#e15759", "#59a14f", "#f28e2b", "#b07aa1", "#76b7b2", "#edc948", "#9c755f")
#: what the colour plot's axis says: the values are drivers.colour.delta_e's
DELTA_E_LABEL = "ΔE (CIEDE2000)"
WIDTH_IN = 9.0
#: matplotlib's rc settings for every plot (keys as matplotlib's RcKeyType, checked by matplotlib when used)
_RC: dict[Any, Any] = {"svg.fonttype": "none", "svg.hashsalt": "bt-lab", "path.simplify": False, "font.size": 9.0,
                       "font.family": "sans-serif", "axes.spines.top": False}


def time_unit(span_s: float) -> tuple[str, float]:
    """The unit a time axis of ``span_s`` seconds reads best in, and its length in seconds."""
    if span_s > 3 * 3600:
        return "h", 3600.0
    if span_s > 600:
        return "min", 60.0
    return "s", 1.0


def _safe(text) -> str:
    """A piece of an SVG id: letters, digits, ``_`` and ``-`` only."""
    return re.sub(r"[^A-Za-z0-9_-]+", "_", str(text))


def _figure(height_in: float):
    import matplotlib
    from matplotlib.figure import Figure

    with matplotlib.rc_context(_RC):
        fig = Figure(figsize=(WIDTH_IN, height_in), dpi=72)
    return fig


def _svg(fig, cls: str, label: str, titles: dict[str, str] | None = None) -> str:
    """The figure as an inline ``<svg class="plot CLS">`` element, with ``<title>`` tooltips by gid."""
    import matplotlib
    from matplotlib.backends.backend_svg import FigureCanvasSVG

    FigureCanvasSVG(fig)
    buf = io.StringIO()
    with matplotlib.rc_context(_RC):
        fig.savefig(buf, format="svg", metadata={"Date": None, "Creator": None, "Format": None, "Type": None})
    text = buf.getvalue()
    text = text[text.index("<svg"):]
    text = re.sub(r"<metadata>.*?</metadata>\s*", "", text, flags=re.S)
    text = text.replace("<svg ", f'<svg class="plot {cls}" role="img" aria-label="{html.escape(label)}" ', 1)
    for gid, tip in (titles or {}).items():
        text = text.replace(f'<g id="{gid}">', f'<g id="{gid}"><title>{html.escape(tip)}</title>', 1)
    return text.strip()


def _rc(fn):
    """Run a plotting function inside the report's rc settings."""
    def wrapped(*args, **kwargs):
        import matplotlib

        with matplotlib.rc_context(_RC):
            return fn(*args, **kwargs)

    wrapped.__name__, wrapped.__doc__ = fn.__name__, fn.__doc__
    return wrapped


@_rc
def titration_svg(run: RunFolder) -> str | None:
    """pH against the titrant's total volume (a point per row of data/titration.csv), dpH/dV on a second
    axis, the inflections marked and labelled; None without pH readings."""
    rows = run.titration
    if not rows:
        return None
    analysis = analyse_titration(run)
    name = titrant(run) or "titrant"
    vols = [r["total_dispensed_ml"] for r in rows]
    phs = [r["measured_pH"] for r in rows]
    fig = _figure(4.4)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(vols, phs, "-o", color="#1f4e79", markersize=3, linewidth=1.8, label="pH", gid="ph-curve")
    ax.set_xlabel(f"Total {name} dispensed (mL)")
    ax.set_ylabel("pH")
    ax.set_xlim(left=min(0.0, min(vols)))
    ax.grid(True, color="#eeeeee")
    titles = {"ph-curve": f"{len(rows)} pH readings (data/titration.csv)"}
    deriv = analysis["derivative"]
    handles = ax.get_lines()[:1]
    if deriv is not None:
        ax2 = ax.twinx()
        ax2.spines["top"].set_visible(False)
        (d_line,) = ax2.plot(analysis["volumes_ml"], deriv, "--", color="#d62728", linewidth=1.4, label="dpH/dV",
                             gid="derivative")
        ax2.set_ylabel("dpH/dV (pH/mL)")
        ax2.set_ylim(bottom=min(0.0, float(deriv.min())))
        handles.append(d_line)
    mid = (ax.get_xlim()[0] + ax.get_xlim()[1]) / 2
    for k, inf in enumerate(analysis["inflections"], start=1):
        text = f"inflection {k}: pH {inf.ph:.2f} at {inf.volume_ml:.1f} mL"
        ax.axvline(inf.volume_ml, color="#555555", linestyle=":", linewidth=1, gid=f"inflection-line-{k}")
        ax.plot([inf.volume_ml], [inf.ph], "o", markersize=9, markerfacecolor="none", markeredgecolor="black",
                markeredgewidth=1.8, gid=f"inflection-{k}")
        ax.annotate(text, (inf.volume_ml, inf.ph), xytext=(8 if inf.volume_ml < mid else -8, -14),
                    textcoords="offset points", ha="left" if inf.volume_ml < mid else "right", fontweight="bold")
        titles[f"inflection-{k}"] = f"{text}, dpH/dV {inf.slope_ph_per_ml:.3g} pH/mL"
    ax.legend(handles=handles, loc="upper center", frameon=False, ncol=2)
    fig.subplots_adjust(left=0.08, right=0.91, top=0.95, bottom=0.13)
    return _svg(fig, "titration-plot", "titration curve", titles)


def _time_series(series: dict[str, list[tuple[float, float]]], cls: str, label: str, ylabel: str,
                 gid_prefix: str, fmt: str, ymin: float | None = None) -> str:
    times = [t for pts in series.values() for t, _ in pts]
    unit, scale = time_unit(max(times) - min(0.0, min(times)))
    fig = _figure(3.4)
    ax = fig.add_subplot(1, 1, 1)
    titles = {}
    for k, (key, pts) in enumerate(sorted(series.items())):
        gid = f"{gid_prefix}-{_safe(key)}"
        ax.plot([t / scale for t, _ in pts], [v for _, v in pts], "-o", color=SERIES_COLOURS[k % len(SERIES_COLOURS)],
                markersize=3.5, linewidth=1.8, label=key, gid=gid)
        last_t, last_v = pts[-1]
        titles[gid] = f"{key}: {len(pts)} point(s), the last {fmt.format(last_v)} at {last_t / scale:.2f} {unit}"
    ax.set_xlabel(f"Time since the start ({unit})")
    ax.set_ylabel(ylabel)
    ax.set_xlim(left=min(0.0, min(times) / scale))
    if ymin is not None:
        ax.set_ylim(bottom=ymin)
    ax.grid(True, color="#eeeeee")
    ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
    fig.subplots_adjust(left=0.08, right=0.84, top=0.94, bottom=0.16)
    return _svg(fig, cls, label, titles)


@_rc
def colour_svg(run: RunFolder) -> str | None:
    """Delta E (CIEDE2000, against the vial's first image) against time, a series per vial; None without
    colour measurements."""
    series = colour_series(run)
    if not series:
        return None
    return _time_series(series, "colour-plot", "colour change", DELTA_E_LABEL, "delta-e", "ΔE {:.2f}", 0.0)


@_rc
def temperature_svg(run: RunFolder) -> str | None:
    """Every temperature reading against time, a series per probe; None without temperature readings."""
    series = temperature_series(run)
    if not series:
        return None
    return _time_series(series, "temperature-plot", "temperature", "Temperature (°C)", "temperature", "{:.1f} °C")


def _step_spans(run: RunFolder, steps: list[tuple[str, str]]) -> list[dict]:
    """When each top-level step ran (s since the start): from where the step before it finished (or its
    own first event) to its own last ``node_finished`` (or its last event, when it never finished)."""
    from .outcomes import node_path

    first: dict[str, float] = {}
    last: dict[str, float] = {}
    finished: dict[str, float] = {}
    for e in run.events:
        p = node_path(e)
        if not p:
            continue
        t = run.rel(e.get("time"))
        for path, _ in steps:
            if p == path or p.startswith(path + "/"):
                first.setdefault(path, t)
                last[path] = t
                if isinstance(e, ev.NodeFinished) and p == path:
                    finished[path] = t
                break
    out = []
    previous_end = None
    for k, (path, name) in enumerate(steps):
        if path not in first:
            continue
        end = finished.get(path, last[path])
        start = previous_end if previous_end is not None and previous_end <= first[path] else first[path]
        out.append({"index": k + 1, "path": path, "name": name, "start": start, "end": end,
                    "finished": path in finished})
        previous_end = end
    return out


@_rc
def timeline_svg(run: RunFolder, steps: list[tuple[str, str]] | None = None) -> str | None:
    """The run on its clock: the top-level ``steps`` ((path, name), in order) with their names, every
    action as a bar in a lane per kind (failed ones outlined red, unfinished ones faded up to where their
    session ended), each relay's on spans in a lane of its own (the switching actions marked in it), pH
    and temperature readings as ticks, leaf failures as red lines. None when nothing happened."""
    from matplotlib.patches import Rectangle

    acts = actions(run)
    readings = [run.rel(e.get("time", run.t0)) for e in run.of(ev.Measurement)]
    failures = [(run.rel(e.get("time", run.t0)), e) for e in run.of(ev.LeafFailed)]
    if not acts and not readings and not failures:
        return None
    relays = relay_spans(run)
    spans = _step_spans(run, steps or [])
    end = max([run.rel(run.t_end)] + [a["end"] or a["start"] for a in acts] + [1e-9])
    unit, scale = time_unit(end)
    kinds = [k for k in ACTION_KINDS if k != "relay"] + sorted({str(a["kind"]) for a in acts} - set(ACTION_KINDS))
    relay_names = sorted(set(relays) | {str((a["started"] or a["finished"] or {}).get("relay"))
                                        for a in acts if a["kind"] == "relay"})
    lanes = (["steps"] if spans else []) + kinds + [f"relay {r}" for r in relay_names] + \
        (["readings"] if readings else [])
    fig = _figure(0.9 + 0.34 * len(lanes))
    ax = fig.add_subplot(1, 1, 1)
    ax.set_xlim(0.0, end / scale * 1.005)
    ax.set_ylim(len(lanes), 0)
    ax.set_yticks([i + 0.5 for i in range(len(lanes))], lanes)
    ax.tick_params(axis="y", length=0)
    for i in range(1, len(lanes)):
        ax.axhline(i, color="#f0f0f0", linewidth=0.8)
    ax.set_xlabel(f"Run clock ({unit})")
    for side in ("top", "right", "left"):
        ax.spines[side].set_visible(False)
    width_units = end / scale * 1.005
    min_w = width_units * 0.002
    px_per_unit = (WIDTH_IN * 72 * 0.80) / width_units
    titles: dict[str, str] = {}
    names = {p: n for p, n in (steps or [])}

    for k, s in enumerate(spans):
        x0, x1 = s["start"] / scale, s["end"] / scale
        gid = f"step-{s['index']}"
        ax.add_patch(Rectangle((x0, 0.12), max(min_w, x1 - x0), 0.76, facecolor="#e3ecf7" if k % 2 == 0 else
                               "#cddbee", edgecolor="#9fb4d0", linewidth=0.6, gid=gid))
        label = f"{s['index']}. {s['name']}"
        if (x1 - x0) * px_per_unit > 4.3 * len(label) + 6:
            ax.text((x0 + x1) / 2, 0.5, label, ha="center", va="center", fontsize=7.5, clip_on=True)
        elif (x1 - x0) * px_per_unit > 4.3 * len(str(s["index"])) + 4:
            ax.text((x0 + x1) / 2, 0.5, str(s["index"]), ha="center", va="center", fontsize=7.5, clip_on=True)
        titles[gid] = (f"step {s['index']}: {s['name']} ({s['path']}), {s['start']:.1f} s to {s['end']:.1f} s"
                       + ("" if s["finished"] else ", did not finish"))

    def lane_of(a) -> int:
        if a["kind"] == "relay":
            relay = str((a["started"] or a["finished"] or {}).get("relay"))
            return lanes.index(f"relay {relay}")
        return lanes.index(str(a["kind"]))

    for relay, items in relays.items():
        y = lanes.index(f"relay {relay}")
        for n, span in enumerate(items):
            gid = f"relay-on-{_safe(relay)}-{n}"
            x0, x1 = span["start"] / scale, span["end"] / scale
            ax.add_patch(Rectangle((x0, y + 0.3), max(min_w, x1 - x0), 0.4, facecolor="#fbd6a8", edgecolor="none",
                                   gid=gid))
            titles[gid] = (f"{relay} on from {span['start']:.1f} s to {span['end']:.1f} s"
                           + (" (still on when its session ended: the safe state switched it off)"
                              if span["open"] else ""))
    for n, a in enumerate(acts):
        bar_y = lane_of(a) + 0.15
        x0 = a["start"] / scale
        x1 = (a["end"] if a["end"] is not None else a["cut"]) / scale
        state = "pending" if a["ok"] is None else "ok" if a["ok"] else "failed"
        colour = KIND_COLOURS.get(str(a["kind"]), "#888888")
        styles: dict[str, dict[str, Any]] = {
            "ok": dict(facecolor=colour, edgecolor="none"),
            "failed": dict(facecolor="#ef9a9a", edgecolor="#c62828", linewidth=1.5),
            "pending": dict(facecolor=colour, edgecolor="#333333", linestyle="--", alpha=0.5)}
        style = styles[state]
        gid = f"bar-{_safe(a['kind'])}-{state}-{n}"
        ax.add_patch(Rectangle((x0, bar_y), max(min_w, x1 - x0), 0.7, gid=gid, **style))
        fin = a["finished"] or {}
        started = a["started"] or {}
        detail = ", ".join(f"{k} {fin.get(k) if k in fin else started.get(k)}"
                           for k in ("skill", "object", "reagent", "relay", "on", "name", "vial")
                           if k in fin or k in started)
        dur = "" if a["end"] is None else f", {a['end'] - a['start']:.1f} s"
        why = f" - {fin.get('reason')}" if fin.get("reason") else ""
        path = str(a["path"] or a["id"].split("#")[0])
        step = next((n for p, n in names.items() if path == p or path.startswith(p + "/")), None)
        titles[gid] = (f"{a['id']} ({a['kind']}{': ' + detail if detail else ''}) at {a['start']:.1f} s{dur}{why}"
                       + (f"; step: {step}" if step else ""))
    if readings:
        y = lanes.index("readings")
        ax.vlines([t / scale for t in readings], y + 0.25, y + 0.75, color="#1f4e79", linewidth=0.8, gid="readings")
        titles["readings"] = f"{len(readings)} readings"
    for n, (t, e) in enumerate(failures):
        gid = f"failure-{n}"
        ax.axvline(t / scale, color="#c62828", linestyle=":", linewidth=1.2, gid=gid)
        titles[gid] = f"{e.get('path')} failed at {t:.1f} s: {e.get('reason')}"
    fig.subplots_adjust(left=0.15, right=0.98, top=0.98, bottom=max(0.06, 0.45 / (0.9 + 0.34 * len(lanes))))
    return _svg(fig, "timeline", "timeline", titles)
