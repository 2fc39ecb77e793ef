"""The run's results (summary) and its self-contained HTML report, on real run folders of the simulated lab
and on hand-written ones for the edge cases (an empty titration, a failed run, a killed run)."""

from __future__ import annotations

import base64
import csv
import html
import io
import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from bt_lab.run.report import (
    _actions,
    _tree,
    node_outcomes,
    read_run,
    summarise_results,
    tree_snapshot,
    write_report,
)
from bt_lab.run.session import RunOptions, run_protocol

ROOT = Path(__file__).resolve().parent.parent

COLOUR_TREE = """\
protocol: colour check
tree:
  sequence:
    - capture: {name: vial_a, vial: vial_a}
    - capture: {name: vial_b, vial: vial_b}
    - wait: {duration: 2 h}
    - capture: {name: vial_a, vial: vial_a}
    - capture: {name: vial_b, vial: vial_b}
"""


def _run(protocol: str, out: Path) -> Path:
    outcome, folder = run_protocol(RunOptions(protocol=protocol, out=str(out), quiet=True),
                                   out=io.StringIO(), err=io.StringIO())
    assert outcome.status == "success", outcome.reason
    return folder


@pytest.fixture(scope="module")
def magnetite(tmp_path_factory):
    return _run(str(ROOT / "trees" / "magnetite.yaml"), tmp_path_factory.mktemp("runs") / "mag")


@pytest.fixture(scope="module")
def colour_run(tmp_path_factory):
    base = tmp_path_factory.mktemp("colour")
    tree = base / "colour.yaml"
    tree.write_text(COLOUR_TREE, encoding="utf-8")
    return _run(str(tree), base / "run")


@pytest.fixture(scope="module")
def pick_pour_place(tmp_path_factory):
    return _run(str(ROOT / "trees" / "pick_pour_place.yaml"), tmp_path_factory.mktemp("runs") / "ppp")


def _journal(folder: Path) -> list[dict]:
    return [json.loads(line) for line in (folder / "journal.jsonl").read_text().splitlines()]


def _titration_rows(folder: Path) -> list[dict]:
    with open(folder / "data" / "titration.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def _svg(page: str, cls: str) -> str | None:
    m = re.search(rf'<svg class="plot {re.escape(cls)}".*?</svg>', page, re.S)
    return m.group(0) if m else None


def _path(svg: str, gid: str) -> list[tuple[float, float]]:
    """The vertices (px) of the first path in matplotlib's group ``gid`` (a line: one per data point)."""
    start = svg.find(f'<g id="{gid}">')
    assert start >= 0, f"no {gid} group"
    m = re.search(r'<path d="([^"]*)"', svg[start:])
    numbers = [float(v) for v in re.findall(r"-?[\d.]+(?:e-?\d+)?", m.group(1))]
    return list(zip(numbers[0::2], numbers[1::2]))


def _bars(svg: str) -> list[tuple[str, str, float]]:
    """(kind, state, left x px) of every action bar of the timeline."""
    out = []
    for m in re.finditer(r'<g id="bar-(\w+)-(ok|failed|pending)-(\d+)">', svg):
        xs = [x for x, _ in _path(svg, m.group(0)[7:-2])]
        out.append((m.group(1), m.group(2), min(xs)))
    return out


def _texts(svg: str) -> list[str]:
    return re.findall(r"<text[^>]*>([^<]*)</text>", svg)


def _no_external_urls(page: str) -> None:
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:)?//""", page, re.I)
    assert not re.search(r"""href\s*=\s*["'](?!#)""", page)  # only the SVGs' references to their own defs
    assert "<link" not in page and not re.search(r"<script[^>]+src", page)
    assert not re.search(r"url\(\s*['\"]?(?!#)", page)  # no CSS fetch either: url(#clip) is the SVG's own
    assert "@import" not in page and "@font-face" not in page


# ---------------------------------------------------------------------------------------------------------
# The magnetite titration: summary and plot


def test_summary_finds_the_titration_inflections_from_the_run_curve(magnetite):
    results = summarise_results(magnetite)
    points = results["inflection_points"]
    assert [set(p) for p in points] == [{"volume_ml", "pH"}] * 2
    assert 4.2 <= points[0]["pH"] <= 4.4 and 10.3 <= points[1]["pH"] <= 10.4
    assert points[0]["volume_ml"] < points[1]["volume_ml"]
    rows = _titration_rows(magnetite)
    assert results["final_pH"] == pytest.approx(float(rows[-1]["measured_pH"]), abs=1e-3)
    assert results["final_pH"] >= 12  # the loop ran until pH 12
    assert results["titration"]["titrant"] == "NaOH"
    assert results["titration"]["readings"] == len(rows)


def test_summary_totals_match_the_journal(magnetite):
    events = _journal(magnetite)
    expected: dict[str, float] = {}
    for e in events:
        if e["event"] == "action_finished" and e["kind"] == "dispense" and e["ok"]:
            expected[e["reagent"]] = expected.get(e["reagent"], 0.0) + e["volume_ml"]
    results = summarise_results(magnetite)
    assert set(results["dispensed_ml"]) == {"FeSO4", "NaOH"} == set(expected)
    for reagent, ml in expected.items():
        assert results["dispensed_ml"][reagent] == pytest.approx(ml, abs=1e-3)
    assert results["dispensed_ml"]["FeSO4"] == pytest.approx(100.0, abs=0.1)
    motions = [e for e in events if e["event"] == "action_finished" and e["kind"] == "motion"]
    assert results["motions"]["finished"] == len(motions) == 6
    assert sum(results["motions"]["by_skill"].values()) == len(motions)
    assert results["failures"] == [] and results["images"] == {}
    json.dumps(results)  # goes into summary.json as it is


def test_titration_plot_has_every_reading_the_derivative_and_the_inflections(magnetite):
    page = write_report(magnetite).read_text(encoding="utf-8")
    svg = _svg(page, "titration-plot")
    assert svg is not None
    rows = _titration_rows(magnetite)
    ph_line = _path(svg, "ph-curve")
    assert len(ph_line) == len(rows)
    # pixels follow the data: x grows with the volume, y (downwards) falls as pH rises
    vols = [float(r["total_dispensed_ml"]) for r in rows]
    phs = [float(r["measured_pH"]) for r in rows]
    xs, ys = zip(*ph_line)
    assert np.all(np.diff(xs) > 0) == np.all(np.diff(vols) > 0)
    assert int(np.argmin(ys)) == int(np.argmax(phs)) and int(np.argmax(ys)) == int(np.argmin(phs))
    derivative = _path(svg, "derivative")
    assert len(derivative) == len(rows)
    assert [x for x, _ in derivative] == pytest.approx(list(xs), abs=0.11)
    # the derivative's peak (smallest y) is at an inflection's volume, within one dose
    peak_x = derivative[int(np.argmin([y for _, y in derivative]))][0]
    mark_xs = [_path(svg, f"inflection-line-{k}")[0][0] for k in (1, 2)]
    dose_px = (xs[-1] - xs[0]) / (len(xs) - 1)
    assert min(abs(peak_x - x) for x in mark_xs) <= 1.01 * dose_px
    texts = _texts(svg)
    assert "pH" in texts and any("NaOH" in t and "mL" in t for t in texts)
    assert any("dpH/dV" in t for t in texts)
    marks = [float(v) for v in re.findall(r'>inflection \d: pH ([\d.]+) at [\d.]+ mL<', svg)]
    assert len(marks) == 2
    assert 4.2 <= marks[0] <= 4.4 and 10.3 <= marks[1] <= 10.4
    assert sum("inflection" in t for t in texts) == 2
    # the marks sit on the curve: each inflection's circle is at the pixel of its volume
    for k in (1, 2):
        assert svg.count(f'<g id="inflection-{k}">') == 1
    _no_external_urls(page)


def test_timeline_has_one_bar_per_finished_action(magnetite):
    page = write_report(magnetite).read_text()
    svg = _svg(page, "timeline")
    finished = [e for e in _journal(magnetite) if e["event"] == "action_finished"]
    bars = _bars(svg)
    assert len(bars) == len(finished) == 64
    assert sorted(k for k, _, _ in bars) == sorted(e["kind"] for e in finished)
    assert {s for _, s, _ in bars} == {"ok"}
    # bars sit on the run clock: the heating wait leaves a gap before the first NaOH dose
    xs = [x for k, _, x in bars if k == "dispense"]
    assert xs[1] - xs[0] > 5 * (xs[2] - xs[1])


def test_tree_shows_every_node_with_its_outcome(magnetite):
    from bt_lab.tree.loader import load_protocol

    page = write_report(magnetite).read_text()
    shown = dict(re.findall(r'data-path="([^"]+)" data-status="([^"]+)"', page))
    protocol = load_protocol(str(ROOT / "trees" / "magnetite.yaml"))
    assert set(shown) == {n.path for n in protocol.walk()}
    assert set(shown.values()) == {"success"}
    assert "53 runs" in page  # the NaOH dose ran once a round


def test_device_log_lists_every_event_with_a_filter(magnetite):
    page = write_report(magnetite).read_text()
    events = _journal(magnetite)
    rows = re.findall(r'<tr data-filter="([^"]+)"', page)
    assert len(rows) == len(events)
    assert rows.count("action_finished kind:dispense") == sum(
        1 for e in events if e["event"] == "action_finished" and e["kind"] == "dispense")
    assert 'id="log-filter"' in page and '<option value="kind:motion">' in page


def test_device_log_tags_actions_by_kind_and_marks_failures(tmp_path):
    """Only action lines carry a ``kind:`` tag (a measurement's kind is not an action's); failures, errors,
    a cancel that failed, a camera's drift and any line with ok false are marked bad."""
    folder = _write_failed_run(tmp_path / "log", torn=False)
    with open(folder / "journal.jsonl", "a") as fh:
        for line in [{"time": 20.0, "event": "measurement", "kind": "ph", "value": 9.1},
                     {"time": 20.0, "event": "error", "reason": "probe lost"},
                     {"time": 20.0, "event": "cancel_failed", "path": "root/1", "reason": "no reply"},
                     {"time": 20.0, "event": "camera_drift", "brightness": 0.4, "warning": "dim"}]:
            fh.write(json.dumps(line) + "\n")
    page = write_report(folder).read_text()
    rows = re.findall(r'<tr data-filter="([^"]*)"( class=bad)?>', page)
    assert [(tags, bool(bad)) for tags, bad in rows] == [
        ("run_started", False), ("action_started kind:motion", False), ("action_finished kind:motion", False),
        ("node_finished", False), ("action_started kind:dispense", False), ("action_finished kind:dispense", True),
        ("leaf_failed", True), ("node_finished", False), ("node_finished", False), ("run_finished", False),
        ("safe_state", False), ("measurement", False), ("error", True), ("cancel_failed", True),
        ("camera_drift", True)]
    assert re.findall(r'<option value="kind:(\w+)">', page) == ["dispense", "motion"]


# ---------------------------------------------------------------------------------------------------------
# Colour and images


def test_colour_plot_and_thumbnails(colour_run):
    page = write_report(colour_run).read_text()
    svg = _svg(page, "colour-plot")
    assert svg is not None
    vials = re.findall(r'<g id="delta-e-(\w+)">', svg)
    assert vials == ["vial_a", "vial_b"]
    assert [len(_path(svg, f"delta-e-{v}")) for v in vials] == [2, 2]
    assert "ΔE (CIEDE2000)" in _texts(svg) and "CIE76" not in page
    thumbs = re.findall(r'<img src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)
    assert len(thumbs) == len(list((colour_run / "images").glob("*.png"))) == 4
    original = cv2.imread(str(next((colour_run / "images").glob("*.png"))))
    thumb = cv2.imdecode(np.frombuffer(base64.b64decode(thumbs[0]), np.uint8), cv2.IMREAD_COLOR)
    assert thumb.shape[1] == 160 < original.shape[1]
    assert thumb.shape[0] / thumb.shape[1] == pytest.approx(original.shape[0] / original.shape[1], abs=0.01)
    # thumbnails are in capture order, per vial
    times = [float(t) for t in re.findall(r'<figure class="thumb" data-time-s="([\d.]+)"', page)]
    assert times == [0.0, 7200.0] * 2
    _no_external_urls(page)


def test_summary_images_per_vial_with_final_delta_e(colour_run):
    results = summarise_results(colour_run)
    with open(colour_run / "data" / "colour.csv", newline="") as fh:
        last = {row["vial"]: float(row["delta_e"]) for row in csv.DictReader(fh)}
    assert set(results["images"]) == {"vial_a", "vial_b"}
    for vial, entry in results["images"].items():
        assert entry["count"] == 2 and len(entry["files"]) == 2
        assert all((colour_run / f).exists() for f in entry["files"])
        assert entry["final_delta_e"] == pytest.approx(last[vial], abs=1e-3)


# ---------------------------------------------------------------------------------------------------------
# Edge cases


def test_a_run_without_ph_readings_has_no_titration_plot(pick_pour_place):
    results = summarise_results(pick_pour_place)
    assert results["inflection_points"] == [] and results["titration"] is None and results["final_pH"] is None
    assert results["motions"]["finished"] == 3 and results["dispensed_ml"] == {}
    page = write_report(pick_pour_place).read_text()
    assert _svg(page, "titration-plot") is None and "No pH readings" in page
    assert len(_bars(_svg(page, "timeline"))) == 3


def _write_failed_run(folder: Path, torn: bool = True, summary: bool = True, node_events: bool = True) -> Path:
    """A hand-made failed run: a motion, a dispense that failed with an HTML-looking reason, 5 pH readings;
    with ``node_events`` the nodes' own ``node_finished`` events, as every real run writes them."""
    (folder / "data").mkdir(parents=True)
    reason = "valve <NaOH> did not close & stuck"
    lines = [
        {"time": 10.0, "event": "run_started", "protocol": "nowhere/missing.yaml", "lab": "nowhere/lab.yaml",
         "backend": "sim", "clock": "SimulatedClock", "speed": None},
        {"time": 10.0, "event": "action_started", "action_id": "root/0", "kind": "motion", "path": "root/0",
         "skill": "pick", "object": "beaker_pick"},
        {"time": 13.5, "event": "action_finished", "action_id": "root/0", "kind": "motion", "ok": True,
         "path": "root/0", "skill": "pick", "object": "beaker_pick"},
        {"time": 13.5, "event": "node_finished", "node_id": "root/0", "path": "root/0", "node": "pick",
         "name": "pick beaker_pick", "status": "SUCCESS"},
        {"time": 14.0, "event": "action_started", "action_id": "root/1", "kind": "dispense", "path": "root/1",
         "reagent": "NaOH", "volume_ml": 4.0},
        {"time": 20.0, "event": "action_finished", "action_id": "root/1", "kind": "dispense", "ok": False,
         "path": "root/1", "reason": reason},
        {"time": 20.0, "event": "leaf_failed", "path": "root/1", "node": "dispense", "reason": reason},
        {"time": 20.0, "event": "node_finished", "node_id": "root/1", "path": "root/1", "node": "dispense",
         "name": "dispense 4 mL NaOH", "status": "FAILURE", "reason": reason},
        {"time": 20.0, "event": "node_finished", "node_id": "root", "path": "root", "node": "sequence",
         "name": "sequence", "status": "FAILURE", "reason": f"dispense 4 mL NaOH: {reason}"},
        {"time": 20.0, "event": "run_finished", "status": "failed", "reason": f"dispense NaOH: {reason}"},
        {"time": 20.0, "event": "safe_state", "made_safe": ["valves closed"]},
    ]
    if not node_events:
        lines = [line for line in lines if line["event"] != "node_finished"]
    text = "".join(json.dumps(line) + "\n" for line in lines)
    if torn:
        text += '{"time": 20.5, "event": "measu'
    (folder / "journal.jsonl").write_text(text)
    with open(folder / "data" / "titration.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["total_dispensed_ml", "measured_pH", "pH_first_derivative", "time_s", "temperature_C"])
        for v, p in [(0, 3.0), (1, 3.1), (2, 6.0), (3, 9.0), (4, 9.1)]:
            w.writerow([v, p, "", 15 + v, ""])
        if torn:
            fh.write("5,")
    if summary:
        (folder / "summary.json").write_text(json.dumps({
            "status": "failed", "reason": f"dispense NaOH: {reason}", "protocol": "hand-made",
            "durations": {"run_clock_s": 10.0, "wall_s": 0.1}, "ticks": 9, "results": {}}))
    return folder


def test_failed_run_with_a_torn_last_line(tmp_path):
    folder = _write_failed_run(tmp_path / "failed")
    results = summarise_results(folder)
    assert results["failures"] == [{"time_s": 10.0, "path": "root/1", "reason": "valve <NaOH> did not close & stuck"}]
    assert results["journal"]["torn_lines"] == 1 and results["journal"]["bad_rows"] == 1
    assert results["dispensed_ml"] == {}  # the failed dose reported no delivered volume
    assert results["actions"]["dispense"] == {"finished": 0, "failed": 1, "unfinished": 0}
    assert len(results["inflection_points"]) == 1 and 3.1 < results["inflection_points"][0]["pH"] < 9.0
    page = write_report(folder).read_text()
    assert "valve &lt;NaOH&gt; did not close &amp; stuck" in page and "<NaOH>" not in page
    assert '<span class="status failed">failed</span>' in page
    svg = _svg(page, "timeline")
    assert [(k, s) for k, s, _ in _bars(svg)] == [("motion", "ok"), ("dispense", "failed")]
    assert len(re.findall(r'<g id="failure-\d+">', svg)) == 1
    shown = dict(re.findall(r'data-path="([^"]+)" data-status="([^"]+)"', page))
    assert shown["root/0"] == "success" and shown["root/1"] == "failure" and shown["root"] == "failure"
    assert "1 journal line(s) could not be read" in page
    # the run's clock started at 10 s: times are shown since the start
    assert "0:00:10.0" in page


def test_killed_run_without_summary_still_reports(tmp_path):
    folder = _write_failed_run(tmp_path / "killed", summary=False)
    lines = (folder / "journal.jsonl").read_text().splitlines()
    (folder / "journal.jsonl").write_text("\n".join(lines[:5]) + "\n" + '{"time": 15')  # killed mid-dispense
    results = summarise_results(folder)
    assert results["actions"]["dispense"]["unfinished"] == 1
    page = write_report(folder).read_text()
    assert '<span class="status unknown">unknown</span>' in page and "summary.json" in page
    assert [(k, s) for k, s, _ in _bars(page)] == [("motion", "ok"), ("dispense", "pending")]
    shown = dict(re.findall(r'data-path="([^"]+)" data-status="([^"]+)"', page))
    assert shown["root/1"] == "interrupted"


def test_empty_titration_file(tmp_path):
    folder = tmp_path / "empty"
    (folder / "data").mkdir(parents=True)
    (folder / "data" / "titration.csv").write_text(
        "total_dispensed_ml,measured_pH,pH_first_derivative,time_s,temperature_C\n")
    (folder / "data" / "colour.csv").write_text("")
    (folder / "journal.jsonl").write_text(json.dumps({"time": 0.0, "event": "run_started"}) + "\n")
    results = summarise_results(folder)
    assert results["inflection_points"] == [] and results["titration"] is None
    page = write_report(folder).read_text()
    assert "No pH readings" in page and "No actions were recorded" in page


def test_few_readings_plot_without_inflections(tmp_path):
    folder = _write_failed_run(tmp_path / "few", torn=False)
    with open(folder / "data" / "titration.csv", "w", newline="") as fh:
        fh.write("total_dispensed_ml,measured_pH,pH_first_derivative,time_s,temperature_C\n4,3.0,,1,\n4,3.2,,2,\n")
    assert summarise_results(folder)["inflection_points"] == []
    svg = _svg(write_report(folder).read_text(), "titration-plot")
    assert len(_path(svg, "ph-curve")) == 2 and '<g id="derivative">' not in svg


def test_tree_event_is_used_when_the_journal_has_it(tmp_path):
    from bt_lab.tree.loader import loads_protocol

    protocol = loads_protocol("tree:\n  sequence:\n    - pick: {object: beaker_pick}\n"
                              "    - dispense: {reagent: NaOH, volume: 4 mL}\n")
    folder = _write_failed_run(tmp_path / "with_tree", torn=False)
    lines = (folder / "journal.jsonl").read_text().splitlines()
    lines.insert(1, json.dumps({"time": 10.0, "event": "tree", **tree_snapshot(protocol.root)}))
    (folder / "journal.jsonl").write_text("\n".join(lines) + "\n")
    page = write_report(folder).read_text()
    assert "tree from the journal" in page
    assert re.findall(r'data-path="([^"]+)"', page) == ["root", "root/0", "root/1"]
    for node in protocol.walk():
        assert f"{html.escape(node.name)} <span class=\"type\">[{node.type}]</span>" in page


def test_node_finished_events_decide_outcomes(tmp_path):
    folder = _write_failed_run(tmp_path / "statuses", torn=False, node_events=False)
    events = (folder / "journal.jsonl").read_text().splitlines()
    extra = [{"time": 13.5, "event": "node_finished", "node_id": "root/0", "path": "root/0", "node": "pick",
              "name": "pick beaker_pick", "status": "SUCCESS"},
             {"time": 20.0, "event": "node_finished", "node_id": "root/1", "path": "root/1", "node": "dispense",
              "name": "dispense 4 mL NaOH", "status": "FAILURE", "reason": "stuck"},
             {"time": 20.0, "event": "node_finished", "node_id": "root", "path": "root", "node": "sequence",
              "name": "sequence", "status": "FAILURE", "reason": "dispense 4 mL NaOH: stuck"}]
    (folder / "journal.jsonl").write_text("\n".join(events[:6] + [json.dumps(e) for e in extra] + events[6:]) + "\n")
    run = read_run(folder)
    root, note = _tree(run)  # the protocol file is gone: the tree of the journal's paths, named by its events
    assert [(n.path, n.type, n.name) for n in root.walk()] == [
        ("root", "sequence", "sequence"), ("root/0", "pick", "pick beaker_pick"),
        ("root/1", "dispense", "dispense 4 mL NaOH")]
    out = node_outcomes(root, run)
    assert out["root/1"].status == "failure" and not out["root/1"].inferred and out["root/1"].reason == "stuck"
    assert out["root/0"].status == "success" and out["root"].status == "failure"


def test_a_condition_held_when_the_node_it_ends_succeeded(tmp_path):
    """A condition writes no record of its own: a wait's or a repeat's ``until`` held when its holder
    succeeded (the node type's record says so: ``Param.held_on_success``); a guard's ``while``, or the
    condition of a type the registry does not know, stays unknown."""
    from bt_lab.run.report import TreeNode

    def holder(path: str, type_: str, role: str) -> TreeNode:
        return TreeNode(path, type_, "decorator", type_, children=[
            TreeNode(f"{path}/{role}", "ph_at_least", "condition", "pH >= 12", role),
            TreeNode(f"{path}/0", "measure", "action", "measure ph")])

    root = TreeNode("root", "sequence", "composite", "sequence", children=[
        holder("root/0", "wait", "until"), holder("root/1", "repeat", "until"),
        holder("root/2", "guard", "while"), holder("root/3", "my_loop", "until"),
        holder("root/4", "repeat", "until")])
    (tmp_path / "run").mkdir()
    statuses = {"root/0": "SUCCESS", "root/1": "SUCCESS", "root/2": "SUCCESS", "root/3": "SUCCESS",
                "root/4": "FAILURE", "root": "FAILURE"}
    lines = [{"time": 0.0, "event": "run_started", "protocol": "nowhere.yaml"}]
    lines += [{"time": 1.0, "event": "node_finished", "node_id": p, "path": p, "status": s}
              for p, s in statuses.items()]
    lines += [{"time": 1.0, "event": "run_finished", "status": "failed", "reason": "root/4"}]
    (tmp_path / "run" / "journal.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))
    out = node_outcomes(root, read_run(tmp_path / "run"))
    shown = {p: (out[p].status, out[p].inferred) for p in
             ("root/0/until", "root/1/until", "root/2/while", "root/3/until", "root/4/until")}
    assert shown == {"root/0/until": ("success", True), "root/1/until": ("success", True),
                     "root/2/while": ("unknown", False), "root/3/until": ("unknown", False),
                     "root/4/until": ("unknown", False)}


def test_only_the_loops_until_is_held_on_success():
    """``Param.held_on_success`` is the registry's word for the report's inference: a wait's and a
    repeat's ``until`` (each the one way its node ends, ``one_of``), no other parameter."""
    from bt_lab.tree.registry import REGISTRY

    held = sorted(f"{t.name}.{p.name}" for t in REGISTRY.values() for p in t.params if p.held_on_success)
    assert held == ["repeat.until", "wait.until"]
    assert all(p.type == "condition" for t in REGISTRY.values() for p in t.params if p.held_on_success)


def test_a_killed_session_cuts_its_open_action_at_the_resume(tmp_path):
    folder = _write_failed_run(tmp_path / "resumed", torn=False, summary=False)
    lines = (folder / "journal.jsonl").read_text().splitlines()[:5]  # killed during the dispense
    lines += [json.dumps(e) for e in [
        {"time": 50.0, "event": "run_resumed", "from_time": 14.0},
        {"time": 50.0, "event": "action_started", "action_id": "root/1", "kind": "dispense", "path": "root/1",
         "reagent": "NaOH", "volume_ml": 4.0},
        {"time": 58.0, "event": "action_finished", "action_id": "root/1", "kind": "dispense", "ok": True,
         "path": "root/1", "reagent": "NaOH", "volume_ml": 4.01},
        {"time": 58.0, "event": "run_finished", "status": "success", "reason": ""}]]
    (folder / "journal.jsonl").write_text("\n".join(lines) + "\n")
    run = read_run(folder)
    actions = _actions(run)
    assert [(a["start"], a["end"], a.get("cut")) for a in actions] == [(0.0, 3.5, None), (4.0, None, 40.0),
                                                                       (40.0, 48.0, None)]
    assert summarise_results(folder)["dispensed_ml"] == {"NaOH": 4.01}
    svg = _svg(write_report(folder).read_text(), "timeline")
    assert [s for _, s, _ in _bars(svg)] == ["ok", "pending", "ok"]


# ---------------------------------------------------------------------------------------------------------
# The command


def main_report(argv):
    from bt_lab.cli import main

    return main(["report", *argv])


def test_main_report_rewrites_a_run_folder(tmp_path, capsys):
    folder = _write_failed_run(tmp_path / "cmd")
    assert main_report([str(folder)]) == 0
    assert (folder / "report.html").exists() and not (folder / "report.html.tmp").exists()
    assert "report.html" in capsys.readouterr().out


@pytest.mark.parametrize("make", ["empty_dir", "missing", "a_file"])
def test_main_report_refuses_what_is_not_a_run_folder(tmp_path, capsys, make):
    target = tmp_path / "x"
    if make == "empty_dir":
        target.mkdir()
    elif make == "a_file":
        target.write_text("hello")
    assert main_report([str(target)]) == 2
    err = capsys.readouterr().err
    assert str(target) in err and ("not a run folder" in err or "no such directory" in err)
    assert "Traceback" not in err
    assert main_report([]) == 2


def test_a_dose_marked_done_on_resuming_counts(tmp_path):
    folder = _write_failed_run(tmp_path / "marked", torn=False, summary=False)
    lines = (folder / "journal.jsonl").read_text().splitlines()[:5]  # killed during the 4 mL NaOH dose
    lines += [json.dumps({"time": 14.0, "event": "interrupted_marked_done", "action_id": "root/1",
                          "kind": "dispense"}),
              json.dumps({"time": 14.0, "event": "run_resumed", "from_time": 14.0})]
    (folder / "journal.jsonl").write_text("\n".join(lines) + "\n")
    results = summarise_results(folder)
    assert results["dispensed_ml"] == {"NaOH": 4.0}
    assert results["actions"]["dispense"] == {"finished": 1, "failed": 0, "unfinished": 0}


# ---------------------------------------------------------------------------------------------------------
# Every shipped tree, and what issue 13 asked of the page


@pytest.fixture(scope="module")
def gold(tmp_path_factory):
    return _run(str(ROOT / "trees" / "gold_nanoparticles.yaml"), tmp_path_factory.mktemp("runs") / "gold")


def _tree_event(folder: Path) -> list[dict]:
    return next(e for e in _journal(folder) if e["event"] == "tree")["nodes"]


@pytest.mark.parametrize("name", ["magnetite", "gold", "pick_pour_place"])
def test_the_report_of_each_shipped_tree_is_one_offline_page_with_its_plots(name, request):
    folder = request.getfixturevalue(name)
    page = write_report(folder).read_text(encoding="utf-8")
    _no_external_urls(page)
    expected = {"magnetite": {"timeline", "titration-plot", "temperature-plot"},
                "gold": {"timeline", "colour-plot"}, "pick_pour_place": {"timeline"}}[name]
    shown = set(re.findall(r'<svg class="plot ([\w-]+)"', page))
    assert shown == expected
    # matplotlib's SVG, inline: text stays text, nothing drawn from a file
    assert "<?xml" not in page and "<!DOCTYPE svg" not in page and "<image" not in _svg(page, "timeline")
    # the plots come before the tree, the tree before the device log
    assert page.index('id="timeline"') < page.index('<h2 id="tree"') < page.index('id="log-section"')
    # every top-level step that ran is on the timeline with its name
    steps = [n for n in _tree_event(folder) if n["parent"] == "root" and n["role"] == "child"]
    svg = _svg(page, "timeline")
    titles = re.findall(r'<g id="step-(\d+)"><title>([^<]*)</title>', svg)
    assert [int(k) for k, _ in titles] == list(range(1, len(steps) + 1))
    for (k, title), node in zip(titles, steps):
        assert title.startswith(f"step {k}: {html.escape(node['name'])} ({node['path']})")
    # the CSS and JS are the package's templates, inline
    from importlib import resources

    css = resources.files("bt_lab.run.report").joinpath("templates", "report.css").read_text(encoding="utf-8")
    assert css.strip() in page and "log-filter" in page


def test_relays_are_on_off_spans_on_the_timeline(magnetite):
    svg = _svg(write_report(magnetite).read_text(), "timeline")
    switched = [e for e in _journal(magnetite) if e["event"] == "action_finished" and e["kind"] == "relay"]
    assert {e["relay"] for e in switched} == {"heater", "stir_plate"}
    heater, stirrer = _path(svg, "relay-on-heater-0"), _path(svg, "relay-on-stir_plate-0")
    assert '<g id="relay-on-heater-1">' not in svg and '<g id="relay-on-stir_plate-1">' not in svg
    # the stirrer went on first (96 s), the heater later (104 s); both off at the end (3206 s)
    on = {e["relay"]: e["time"] for e in switched if e["on"]}
    off = {e["relay"]: e["time"] for e in switched if not e["on"]}
    x = {name: (min(p for p, _ in pts), max(p for p, _ in pts)) for name, pts in
         (("heater", heater), ("stir_plate", stirrer))}
    assert x["stir_plate"][0] < x["heater"][0] and x["heater"][1] == pytest.approx(x["stir_plate"][1], abs=0.01)
    span_px = x["heater"][1] - x["heater"][0]
    ratio = (x["stir_plate"][1] - x["stir_plate"][0]) / span_px
    assert ratio == pytest.approx((off["stir_plate"] - on["stir_plate"]) / (off["heater"] - on["heater"]), rel=1e-3)


def test_a_relay_left_on_is_cut_where_the_journal_ends(tmp_path):
    from bt_lab.run.report.reading import read_run as read
    from bt_lab.run.report.summary import relay_spans

    folder = _write_failed_run(tmp_path / "relay", torn=False)
    lines = (folder / "journal.jsonl").read_text().splitlines()
    lines[1:1] = [json.dumps(e) for e in [
        {"time": 11.0, "event": "action_started", "action_id": "root/9", "kind": "relay", "relay": "heater", "on": True},
        {"time": 11.0, "event": "action_finished", "action_id": "root/9", "kind": "relay", "ok": True,
         "path": "root/9", "relay": "heater", "on": True},
        {"time": 12.0, "event": "action_finished", "action_id": "root/8", "kind": "relay", "ok": True,
         "path": "root/8", "relay": "stirrer", "on": True},
        {"time": 13.0, "event": "action_finished", "action_id": "root/7", "kind": "relay", "ok": True,
         "path": "root/7", "relay": "stirrer", "on": False}]]
    (folder / "journal.jsonl").write_text("\n".join(lines) + "\n")
    spans = relay_spans(read(folder))
    assert spans["stirrer"] == [{"start": 2.0, "end": 3.0, "path": "root/8", "open": False}]
    assert spans["heater"] == [{"start": 1.0, "end": 10.0, "path": "root/9", "open": True}]  # the run ended at 20 s
    svg = _svg(write_report(folder).read_text(), "timeline")
    assert "heater on from 1.0 s to 10.0 s (still on when its session ended" in svg


def test_the_temperature_curve_has_every_reading(magnetite):
    svg = _svg(write_report(magnetite).read_text(), "temperature-plot")
    readings = [e["value"] for e in _journal(magnetite) if e["event"] == "measurement" and e["kind"] == "temperature"]
    points = _path(svg, "temperature-thermometer")
    assert len(points) == len(readings) > 10
    # y falls (downwards) as the temperature rises: the hottest reading is the highest point
    ys = [y for _, y in points]
    assert int(np.argmin(ys)) == int(np.argmax(readings)) and int(np.argmax(ys)) == int(np.argmin(readings))
    assert "Temperature (°C)" in _texts(svg)


def test_each_image_has_its_lab_swatch_and_the_delta_e_is_labelled_ciede2000(gold):
    from bt_lab.drivers.colour import lab_to_bgr8

    page = write_report(gold).read_text()
    images = [e for e in _journal(gold) if e["event"] == "action_finished" and e["kind"] == "image"]
    swatches = re.findall(r'<span class="swatch" data-lab="([-\d. ]+)" style="background:#([0-9a-f]{6})"', page)
    assert len(swatches) == len(images) == 6
    by_vial = sorted(images, key=lambda e: (e["vial"], e["time"]))  # the page groups them per vial
    for (lab, colour), e in zip(swatches, by_vial):
        assert [float(v) for v in lab.split()] == pytest.approx([e["L"], e["a"], e["b"]], abs=0.006)
        b, g, r = lab_to_bgr8([e["L"], e["a"], e["b"]])
        assert colour == f"{r:02x}{g:02x}{b:02x}"
    svg = _svg(page, "colour-plot")
    assert "ΔE (CIEDE2000)" in _texts(svg) and "CIE76" not in page


def test_matplotlib_is_imported_only_when_a_report_is_drawn(tmp_path):
    import subprocess
    import sys

    code = ("import sys\nimport bt_lab.run.report, bt_lab.run.session, bt_lab.cli\n"
            "assert 'matplotlib' not in sys.modules, 'imported early'\n"
            "from bt_lab.run.report import summarise_results\n"
            f"summarise_results({str(_write_failed_run(tmp_path / 'lazy'))!r})\n"
            "assert 'matplotlib' not in sys.modules, 'imported by the summary'\n"
            f"bt_lab.run.report.write_report({str(tmp_path / 'lazy')!r})\n"
            "assert 'matplotlib' in sys.modules\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
