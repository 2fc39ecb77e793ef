"""The journal's schema (``bt_lab.run.events``): every event a type, one writer, one parser; the event
stream and its subscribers (the data files); numbers at the instruments' resolution; image names."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest

from bt_lab.cli import main
from bt_lab.clock import SimulatedClock
from bt_lab.drivers.titration import TitrationCurve
from bt_lab.run import events as ev
from bt_lab.run.journal import JournalRecorder, image_name, read_events, read_journal
from bt_lab.tree import ledger
from bt_lab.tree.context import Recorder

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def magnetite(tmp_path_factory):
    folder = tmp_path_factory.mktemp("events") / "magnetite"
    assert main(["run", str(ROOT / "trees" / "magnetite.yaml"), "--out", str(folder), "--quiet"]) == 0
    return folder


@pytest.fixture(scope="module")
def gold(tmp_path_factory):
    folder = tmp_path_factory.mktemp("events") / "gold"
    assert main(["run", str(ROOT / "trees" / "gold_nanoparticles.yaml"), "--out", str(folder), "--quiet"]) == 0
    return folder


def _lines(folder: Path) -> list[dict]:
    return [json.loads(line) for line in (folder / "journal.jsonl").read_text().splitlines()]


# -- the schema ----------------------------------------------------------------------------------------------
def test_every_event_name_written_in_the_package_is_in_the_schema():
    """Every ``.event("name"``, ``event="name"`` and ``"event": "name"`` written in bt_lab names a type."""
    written = set()
    for path in (ROOT / "bt_lab").rglob("*.py"):
        if path.parent.name == "sim" or path.name in ("report.py", "view.py", "events.py"):
            continue  # the sim world's own log; readers
        text = path.read_text()
        written |= set(re.findall(r'\.event\(\s*"([a-z_]+)"', text))
        written |= set(re.findall(r'event="([a-z_]+)"', text))
        written |= set(re.findall(r'"event": "([a-z_]+)"', text))
        written |= set(re.findall(r'_tell\("([a-z_]+)"', text))  # the dispenser's valve events
    assert written, "the scan found no event names"
    assert written <= set(ev.EVENTS), written - set(ev.EVENTS)


@pytest.mark.parametrize("run", ["magnetite", "gold"])
def test_every_line_of_a_real_journal_parses_to_its_type_and_writes_back_the_same(run, request):
    folder = request.getfixturevalue(run)
    lines = _lines(folder)
    for line in lines:
        e = ev.parse(line)
        assert type(e) is ev.EVENTS[line["event"]] and not e.extra, line
        assert e.to_json() == line
        assert ev.parse(json.dumps(line)) == e
    assert [type(e) for e in read_events(folder)] == [ev.EVENTS[line["event"]] for line in lines]


def test_parse_keeps_unknown_keys_and_names_and_refuses_a_missing_required_field():
    e = ev.parse({"time": 1.5, "event": "action_finished", "action_id": "root/1", "kind": "relay", "ok": True,
                  "colour_of_the_sky": "blue"})
    assert isinstance(e, ev.ActionFinished) and e.ok is True and e.extra == {"colour_of_the_sky": "blue"}
    assert e.to_json()["colour_of_the_sky"] == "blue" and e.reagent is ev.ABSENT and not e.reagent
    newer = ev.parse({"time": 2, "event": "teleported", "to": "mars"})
    assert isinstance(newer, ev.UnknownEvent) and newer.to_json() == {"time": 2, "event": "teleported", "to": "mars"}
    with pytest.raises(ev.EventError, match="missing action_id"):
        ev.parse({"time": 6, "event": "action_started", "kind": "dispense"})
    for bad in ('{"time": 5}', '[1, 2]', '{"event": "tree", "time": "soon", "nodes": []}', "{not json"):
        with pytest.raises(ev.EventError):
            ev.parse(bad)


def test_absent_and_null_are_different_fields():
    """``vial: null`` (an image without a vial) stays in the line; a field never given stays out."""
    line = {"time": 3.0, "event": "action_started", "action_id": "root/2", "kind": "image", "name": "x", "vial": None}
    e = ev.parse(line)
    assert e.vial is None and e.to_json() == line and "reagent" not in e.to_json()


def test_the_shim_builds_the_type_by_name_and_refuses_unknown_names_and_fields():
    recorder = Recorder()
    seen: list[ev.Event] = []
    recorder.subscribe(seen.append)
    recorder.event("valve_open", action_id="root/1", reagent="NaOH", channel=2, ms=800, before_ml=0.0,
                   up_to_ml=0.4)
    assert isinstance(seen[0], ev.ValveOpen) and seen[0].ms == 800
    assert recorder.events[0] == {"event": "valve_open", "action_id": "root/1", "reagent": "NaOH", "channel": 2,
                                  "ms": 800, "before_ml": 0.0, "up_to_ml": 0.4}
    with pytest.raises(ev.EventError, match="no journal event 'valve_wobbled'"):
        recorder.event("valve_wobbled", action_id="root/1")
    with pytest.raises(ev.EventError, match="valve_open has no field 'colour'"):
        recorder.event("valve_open", action_id="root/1", colour="red")
    assert len(seen) == 1 and len(recorder.events) == 1  # nothing half-recorded


def test_subscribers_get_every_event_in_order_and_can_unsubscribe(tmp_path):
    clock = SimulatedClock()
    recorder = JournalRecorder(tmp_path / "run", clock)
    got: list[ev.Event] = []
    unsubscribe = recorder.subscribe(got.append)
    clock.advance_to(1.23456789)
    recorder.emit(ev.Paused(reason="Ctrl-C"))
    recorder.action_started("root/1", "relay", relay="heater", on=True)
    unsubscribe()
    recorder.emit(ev.Unpaused())
    recorder.close()
    assert [type(e) for e in got] == [ev.Paused, ev.ActionStarted]
    assert got[0].time == 1.235  # what was written: the clock's time, at 1 ms
    assert [e.to_json() for e in got] == read_journal(tmp_path / "run")[:2]


# -- the data files follow the stream ------------------------------------------------------------------------
def _titrate(recorder: JournalRecorder, clock: SimulatedClock, doses: list[float], phs: list[float]) -> None:
    """A condition's pH check before the first dose, then a dose and a measure per round."""
    clock.advance_to(10.0)
    recorder.measurement("ph", phs[0], probe="ph", unit="pH", time_s=10.0, source="condition", dispensed_ml={})
    total = 0.0
    for i, (dose, ph) in enumerate(zip(doses, phs[1:])):
        clock.advance(30.0)
        aid = f"root/3/do/0#r{i}"
        recorder.action_started(aid, "dispense", reagent="NaOH", volume_ml=dose)
        recorder.action_finished(aid, "dispense", reagent="NaOH", volume_ml=dose)
        total += dose
        recorder.measurement("ph", ph, probe="ph", unit="pH", time_s=clock.now(), dispensed_ml={"NaOH": total},
                             action_id=f"root/3/do/1#r{i}")


def _csv(folder: Path, name: str) -> list[dict]:
    with open(folder / "data" / name, newline="") as fh:
        return list(csv.DictReader(fh))


def test_the_titration_starts_with_the_ph_read_before_the_first_dose(tmp_path):
    """(issue 13) the reading at 0 mL was taken (the loop's check) and left out of titration.csv."""
    clock = SimulatedClock()
    recorder = JournalRecorder(tmp_path / "run", clock)
    recorder.temperature_probe = lambda: 45.126
    _titrate(recorder, clock, [4.0, 4.0], [2.013, 2.551, 3.43])
    recorder.close()
    rows = _csv(tmp_path / "run", "titration.csv")
    assert [(r["total_dispensed_ml"], r["measured_pH"], r["pH_first_derivative"]) for r in rows] == [
        ("0.0", "2.01", ""), ("4.0", "2.55", "0.135"), ("8.0", "3.43", "0.22")]
    assert rows[0]["time_s"] == "10.0" and rows[1]["temperature_C"] == "45.13"
    measured = [e for e in read_events(tmp_path / "run") if isinstance(e, ev.Measurement)]
    assert measured[1].pH_first_derivative == 0.135  # the journal line carries the row's slope from 0 mL


def test_no_0_ml_row_when_the_titrant_was_dosed_before_the_reading(tmp_path):
    clock = SimulatedClock()
    recorder = JournalRecorder(tmp_path / "run", clock)
    recorder.action_finished("root/0", "dispense", reagent="NaOH", volume_ml=1.0)
    _titrate(recorder, clock, [4.0], [2.0, 2.5])
    recorder.close()
    rows = _csv(tmp_path / "run", "titration.csv")
    assert [r["total_dispensed_ml"] for r in rows] == ["4.0"] and rows[0]["pH_first_derivative"] == ""


def test_a_resumed_recorder_writes_the_data_files_again_from_the_stream_alone(tmp_path):
    clock = SimulatedClock()
    folder = tmp_path / "run"
    recorder = JournalRecorder(folder, clock)
    _titrate(recorder, clock, [4.0, 4.0, 4.0], [2.0, 2.6, 3.3, 5.1])
    recorder.action_finished("root/5", "image", name="vial_a", vial="vial_a", time_s=clock.now(),
                             L=50.123456, a=-3.14159, b=20.0, delta_e=0.0)
    recorder.close()
    live = {name: (folder / "data" / name).read_text() for name in ("titration.csv", "colour.csv")}
    (folder / "data" / "titration.csv").write_text("total_dispensed_ml\n4,garbage\n4,garbage\n")
    (folder / "data" / "colour.csv").unlink()
    JournalRecorder(folder, clock, resume=True).close()
    assert {name: (folder / "data" / name).read_text() for name in live} == live
    assert _csv(folder, "colour.csv")[0] == {"time_s": "100.0", "vial": "vial_a", "L": "50.12", "a": "-3.14",
                                             "b": "20.0", "delta_e": "0.0"}


def test_the_summary_initial_ph_is_the_ph_before_the_first_dose(magnetite):
    """(issue 13) initial_pH was the pH after the first 4 mL."""
    events = _lines(magnetite)
    first_dose = next(i for i, e in enumerate(events) if e["event"] == "action_started" and e.get("reagent") == "NaOH")
    before = [e for e in events[:first_dose] if e["event"] == "measurement" and e["kind"] == "ph"][-1]
    titration = json.loads((magnetite / "summary.json").read_text())["results"]["titration"]
    assert titration["initial_pH"] == before["value"] < 3.0
    first_row = _csv(magnetite, "titration.csv")[0]
    assert float(first_row["total_dispensed_ml"]) == 0.0 and float(first_row["measured_pH"]) == before["value"]


# -- numbers at the instruments' resolution ------------------------------------------------------------------
def _decimals(x: float) -> int:
    text = repr(float(x))
    if "e" in text:
        return 99
    return len(text.partition(".")[2].rstrip("0"))


def test_the_journal_writes_numbers_at_the_instruments_resolution(magnetite, gold):
    """(issue 13) no 2.0100000000000002: times at 1 ms, volumes at 0.1 uL, pH and degC at 0.01."""
    checked = 0
    for folder in (magnetite, gold):
        for line in _lines(folder):
            e = ev.parse(line)
            for name in ("time", "time_s", "deadline", "at_s", "from_time"):
                if isinstance(line.get(name), float):
                    assert _decimals(line[name]) <= 3, (name, line)
                    checked += 1
            for name, value in line.items():
                if name.endswith("_ml") and isinstance(value, float):
                    assert _decimals(value) <= 4, (name, line)
                    checked += 1
            if isinstance(e, ev.Measurement):
                assert _decimals(e.value) <= 2, line
                checked += 1
    assert checked > 1000


def test_the_data_files_are_written_at_the_instruments_resolution(magnetite, gold):
    digits = {"total_dispensed_ml": 2, "measured_pH": 2, "pH_first_derivative": 3, "time_s": 3, "temperature_C": 2,
              "L": 2, "a": 2, "b": 2, "delta_e": 2}
    rows = _csv(magnetite, "titration.csv") + _csv(gold, "colour.csv")
    assert len(rows) > 40
    for row in rows:
        for name, value in row.items():
            if name in digits and value != "":
                assert len(value.partition(".")[2]) <= digits[name], (name, row)


def test_at_resolution_rounds_float_noise_and_numpy_numbers():
    e = ev.at_resolution(ev.ActionFinished(action_id="r", kind="dispense", volume_ml=2.0100000000000002,
                                           time=np.float64(12.3456789), fill_left_ml=np.float32(99.123456)))
    assert e.to_json() == {"time": 12.346, "event": "action_finished", "action_id": "r", "kind": "dispense",
                           "volume_ml": 2.01, "fill_left_ml": 99.1235}
    assert json.dumps(e.to_json())  # plain JSON


# -- images --------------------------------------------------------------------------------------------------
def test_image_names_follow_the_documented_pattern(gold):
    doc = (ROOT / "docs" / "runs.md").read_text()
    assert "`vial_a_0003612_8s.png`" in doc
    assert image_name("vial_a", 3612.84) == "vial_a_0003612_8s.png"
    assert image_name("vial_a", 3612.84, lambda f: f == "vial_a_0003612_8s.png") == "vial_a_0003612_8s_2.png"
    files = sorted(p.name for p in (gold / "images").glob("*.png"))
    assert len(files) == 6 and all(re.fullmatch(r"vial_[ab]_\d{7}_\ds(_\d+)?\.png", f) for f in files), files
    finished = [e for e in read_events(gold) if isinstance(e, ev.ActionFinished) and e.kind == "image"]
    assert sorted(Path(e.file).name for e in finished) == files


# -- the titration module ------------------------------------------------------------------------------------
def test_titration_curve_slope_is_the_backward_difference():
    curve = TitrationCurve()
    assert curve.add(0.0, 2.0) is None
    assert curve.add(4.0, 3.0) == pytest.approx(0.25)
    assert curve.slope_to(4.0, 3.5) is None  # no titrant since the last row
    assert curve.add(6.0, 4.0) == pytest.approx(0.5)
    assert curve.rows == [(0.0, 2.0), (4.0, 3.0), (6.0, 4.0)]


def test_the_ledger_reads_typed_events_and_journal_dicts_alike(magnetite):
    lines = read_journal(magnetite)
    assert ledger.dispensed(lines) == ledger.dispensed(read_events(magnetite))
    totals, doses = ledger.dispensed(lines)
    assert totals["FeSO4"] == pytest.approx(100.0, abs=1.0) and doses["NaOH"] >= 40


def test_a_preflight_lines_lengths_are_written_to_the_micrometre():
    """A careless read of the journal found pre-flight's deviation at full float precision
    (0.00046766482712507136 m) although docs/runs.md promises no float noise."""
    e = ev.at_resolution(ev.Preflight(path="root/0", ok=True, deviation_m=0.00046766482712507136,
                                      clearance_m=0.012345678901), time=1.0)
    line = ev.to_json(e)
    assert line["deviation_m"] == 0.000468 and line["clearance_m"] == 0.012346
