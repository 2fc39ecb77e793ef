"""The report page: ``render_report(folder)`` (the HTML text) and ``write_report(folder)`` (``report.html``).

One page with no external resource: the CSS and the few lines of JS (the device log's filter) are the
package's templates (``templates/report.{html,css,js}``, read with ``importlib.resources``) put inline; the
plots are matplotlib's inline SVG (``plots``); images are base64 PNG thumbnails downscaled with OpenCV,
each beside a swatch of the vial's measured L*a*b* colour. Sections, top to bottom: the header (status,
files, durations, results), the plots (timeline with the top-level steps, titration, temperature,
colour and the images), the tree with each node's outcome, the device log.
"""

from __future__ import annotations

import base64
import html
import json
import os
from importlib import resources
from pathlib import Path
from string import Template

from bt_lab.clock import hms

from .. import events as ev
from .outcomes import Outcome, TreeNode, build_tree, node_outcomes
from .plots import (
    DELTA_E_LABEL,
    KIND_COLOURS,
    colour_svg,
    temperature_svg,
    time_unit,
    timeline_svg,
    titration_svg,
)
from .reading import RunFolder, as_float, read_run
from .summary import (
    images,
    relay_spans,
    run_status,
    summarise_results,
    temperature_series,
)

__all__ = ["render_report", "write_report", "thumbnail_data_uri", "REPORT_FILE"]

REPORT_FILE = "report.html"
THUMB_WIDTH_PX = 160
MAX_THUMBNAILS = 60  # per report: a long run's images are thinned evenly, first and last kept


def _template(name: str) -> str:
    return resources.files(__package__).joinpath("templates").joinpath(name).read_text(encoding="utf-8")


def _esc(x) -> str:
    return html.escape("" if x is None else str(x), quote=True)


_hms = hms  # the one clock-time format (bt_lab.clock.hms)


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



def _swatch(lab) -> str:
    """A square of the vial's measured colour (CIELAB, shown in sRGB), or a hatched one without it."""
    if lab is None:
        return '<span class="swatch none" title="no L*a*b* recorded"></span>'
    import numpy as np

    from bt_lab.drivers.colour import lab_to_srgb

    r, g, b = (int(round(v * 255)) for v in lab_to_srgb(np.asarray(lab, dtype=float)))
    text = f"L* {lab[0]:.1f}, a* {lab[1]:.1f}, b* {lab[2]:.1f}"
    return (f'<span class="swatch" data-lab="{lab[0]:.2f} {lab[1]:.2f} {lab[2]:.2f}" '
            f'style="background:#{r:02x}{g:02x}{b:02x}" title="{_esc(text)}"></span>')


def _images_html(run: RunFolder) -> str:
    found = images(run)
    if not found:
        return ""
    shown = _thin(sorted(found, key=lambda im: im["time_s"]), MAX_THUMBNAILS)
    unit, scale = time_unit(max(im["time_s"] for im in found))
    groups: dict[str, list[dict]] = {}
    for im in shown:
        groups.setdefault(im["vial"] or im["name"] or "images", []).append(im)
    out = []
    if len(shown) < len(found):
        out.append(f'<p class="note">{len(shown)} of {len(found)} images shown, evenly spread in time.</p>')
    for key, ims in sorted(groups.items()):
        figs = []
        for im in ims:
            uri = thumbnail_data_uri(run.folder / im["file"])
            when = f"{im['time_s'] / scale:.2f} {unit}"
            de = f", ΔE {im['delta_e']:.2f}" if im["delta_e"] is not None else ""
            lab = (f'<br><span class="lab">L* {im["lab"][0]:.1f} a* {im["lab"][1]:.1f} b* {im["lab"][2]:.1f}</span>'
                   if im["lab"] is not None else "")
            body = (f'<img src="{uri}" alt="{_esc(key)} at {when}" width="{THUMB_WIDTH_PX}">' if uri
                    else '<div class="missing">image missing</div>')
            figs.append(f'<figure class="thumb" data-time-s="{im["time_s"]:.1f}"><div class="pair">{body}'
                        f'{_swatch(im["lab"])}</div><figcaption>{_esc(when)}{_esc(de)}{lab}<br>'
                        f'<span class="file">{_esc(im["file"])}</span></figcaption></figure>')
        out.append(f'<div class="vial-images"><h3>{_esc(key)}</h3><div class="thumbs">{"".join(figs)}</div></div>')
    return "".join(out)


# ---------------------------------------------------------------------------------------------------------
# The tree, the device log, the header

_ICONS = {"success": "✓", "failure": "✗", "interrupted": "■", "incomplete": "…", "not reached": "·",
          "unknown": "?"}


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
#: the log's action lines (filtered by their kind too)
_LOG_ACTIONS = (ev.ActionStarted, ev.ActionFinished)
#: the log's lines marked bad (beside any with ok false)
_LOG_BAD = (ev.LeafFailed, ev.Error, ev.CancelFailed, ev.CameraDrift)


def _fields_text(e: ev.Event) -> str:
    parts = []
    for k, v in e.to_json().items():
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
    nodes = e.get("nodes")
    if isinstance(nodes, list):
        parts.append(f"nodes={len(nodes)}")
    return "  ".join(parts)


def _log_html(run: RunFolder) -> str:
    names = sorted({str(e.get("event")) for e in run.events})
    kinds = sorted({str(e.kind) for e in run.events if isinstance(e, _LOG_ACTIONS)})
    options = ['<option value="">all events</option>'] + \
              [f'<option value="{_esc(n)}">{_esc(n)}</option>' for n in names] + \
              [f'<option value="kind:{_esc(k)}">actions: {_esc(k)}</option>' for k in kinds]
    rows = []
    for e in run.events:
        name = str(e.get("event"))
        kind = e.get("kind")
        tags = [name] + ([f"kind:{kind}"] if kind is not None and isinstance(e, _LOG_ACTIONS) else [])
        bad = isinstance(e, _LOG_BAD) or e.get("ok") is False
        t = as_float(e.get("time"))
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
    status, reason = run_status(run)
    started: ev.Event | dict = run.first(ev.RunStarted) or {}
    summary = run.summary or {}
    protocol = summary.get("protocol") or started.get("protocol") or run.folder.name
    durations = summary.get("durations") or {}
    clock = started.get("clock")
    rows = [("protocol file", started.get("protocol")), ("lab", started.get("lab")),
            ("backend", started.get("backend")),
            ("clock", clock + (f" x{started.get('speed'):g}" if started.get("speed") else "") if clock else None)]
    run_clock = durations.get("run_clock_s", run.rel(run.t_end))
    rows.append(("duration (run clock)", f"{_hms(float(run_clock))} ({float(run_clock):.1f} s)"))
    if summary.get("sessions", 1) > 1:
        rows.append(("sessions", f"{summary['sessions']} (resumed); this session "
                                 f"{float(durations.get('this_session_clock_s', 0.0)):.1f} s of run clock"))
    if durations.get("wall_s") is not None:
        rows.append(("duration (wall)", f"{float(durations['wall_s']):.1f} s"))
    if summary.get("ticks") is not None:
        rows.append(("ticks", summary["ticks"]))
    safe = run.last(ev.SafeState)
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




# ---------------------------------------------------------------------------------------------------------
# The page


def _steps(root: TreeNode) -> list[tuple[str, str]]:
    """The protocol's top-level steps: the root's children (path, name), or the root alone."""
    kids = [c for c in root.children if c.role == "child"]
    return [(c.path, c.name) for c in kids] if kids else [(root.path, root.name)]


def _plots_html(run: RunFolder, results: dict, root: TreeNode) -> list[str]:
    sections = []
    steps = _steps(root)
    timeline = timeline_svg(run, steps)
    legend = " ".join(f'<span style="color:{c}">■</span> {k}' for k, c in KIND_COLOURS.items() if k != "relay")
    relays = relay_spans(run)
    if timeline:
        step_list = "".join(f"<li>{_esc(name)} <span class=\"path\">{_esc(path)}</span></li>" for path, name in steps)
        sections.append(
            '<h2 id="timeline">Timeline</h2>'
            f'<p class="note">The top lane: the protocol\'s steps, numbered as below. {legend}; '
            f'{"each relay on (orange spans) in a lane of its own; " if relays else ""}'
            f'failed actions outlined in red, unfinished ones faded; red lines: leaf failures. Hover for '
            f'details.</p>{timeline}<ol class="steps">{step_list}</ol>')
    else:
        sections.append('<h2 id="timeline">Timeline</h2><p>No actions were recorded.</p>')
    titration = titration_svg(run)
    if titration:
        n_inf = len(results.get("inflection_points") or [])
        sections.append('<h2 id="titration">Titration</h2>'
                        f'<p class="note">{len(run.titration)} pH readings (data/titration.csv); the first '
                        f'derivative dpH/dV on the right axis; {n_inf} inflection point(s) found from this curve '
                        f'(maxima of dpH/dV).</p>' + titration + _computed_doses_html(run))
    else:
        sections.append('<h2 id="titration">Titration</h2><p>No pH readings in this run.</p>')
    temperature = temperature_svg(run)
    if temperature:
        count = sum(len(v) for v in temperature_series(run).values())
        sections.append('<h2 id="temperature">Temperature</h2>'
                        f'<p class="note">{count} temperature readings (the journal\'s measurements).</p>'
                        + temperature)
    colour = colour_svg(run)
    pictures = _images_html(run)
    if colour or pictures:
        note = (f'<p class="note">{_esc(DELTA_E_LABEL)} of each vial against its first image; beside each image, '
                'the vial\'s measured L*a*b* colour.</p>')
        sections.append('<h2 id="colour">Colour</h2>' + note + (colour or "<p>No colour measurements.</p>")
                        + pictures)
    return sections


def _computed_doses_html(run: RunFolder) -> str:
    """The doses a ``titrate`` node computed from its readings, in order, by titration (its path)."""
    by_path: dict[str, list[float]] = {}
    for e in run.events:
        if not isinstance(e, ev.ActionStarted):
            continue
        volume = as_float(e.get("volume_ml"))
        if e.computed and volume is not None:
            path = str(e.path or "").rsplit("/dose", 1)[0]
            by_path.setdefault(path, []).append(volume)
    return "".join(f'<p class="note">{_esc(path)}: {len(doses)} doses computed from the readings: '
                   f'{_esc(", ".join(f"{v:.2f}" for v in doses))} mL.</p>' for path, doses in by_path.items())


def render_report(folder) -> str:
    """The report page of a run folder, as HTML text. Raises ``NotARunFolder``."""
    run = read_run(folder)
    results = summarise_results(folder)
    root, tree_note = build_tree(run)
    outcomes = node_outcomes(root, run)
    sections = [_header_html(run, results)]
    sections += _plots_html(run, results, root)
    sections.append('<h2 id="tree">Tree</h2><p class="note">' + _esc(tree_note) + "</p>" + _tree_html(root, outcomes))
    sections.append('<h2 id="log-section">Device log</h2>' + _log_html(run))
    title = (run.summary or {}).get("protocol") or run.folder.name
    return Template(_template("report.html")).substitute(
        title=_esc(title), css=_template("report.css"), js=_template("report.js"), body="".join(sections))


def write_report(folder) -> Path:
    """Write ``folder/report.html`` (replacing it atomically) and return its path. Raises ``NotARunFolder``."""
    folder = Path(folder)
    text = render_report(folder)
    path = folder / REPORT_FILE
    tmp = folder / (REPORT_FILE + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
    return path
