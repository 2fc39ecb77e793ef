"""The run folder: an append-only journal and data files written as things happen.

``JournalRecorder`` implements the leaves' ``Recorder``:
- ``journal.jsonl``: one JSON object per line, each with ``time`` (the run's clock, s) and ``event``;
  appended and flushed (and fsync'd for actions) as it happens, so a killed run loses nothing.
- ``data/titration.csv``: ``total_dispensed_ml,measured_pH,pH_first_derivative,time_s,temperature_C``,
  a row per pH reading (the paper's columns first).
- ``data/colour.csv``: ``time_s,vial,L,a,b,delta_e``; the images in ``images/``.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from bt_lab.tree.context import Recorder

__all__ = ["JournalRecorder", "read_journal", "well_formed"]

TITRATION_COLUMNS = ["total_dispensed_ml", "measured_pH", "pH_first_derivative", "time_s", "temperature_C"]
COLOUR_COLUMNS = ["time_s", "vial", "L", "a", "b", "delta_e"]


_dumps = json.JSONEncoder(default=str).encode
_text = json.encoder.encode_basestring_ascii  # a str as json.dumps writes it


def _plain(value: Any):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


class JournalRecorder(Recorder):
    """Writes a run into ``folder``. ``clock`` gives every line its ``time``. ``titrant`` names the
    reagent whose total makes the titration's x axis (default: the reagent dispensed last before a pH
    reading, which is the titrant in a titration loop)."""

    def __init__(self, folder, clock, titrant: str | None = None, resume: bool = False):
        super().__init__()
        self.folder = Path(folder)
        (self.folder / "data").mkdir(parents=True, exist_ok=True)
        (self.folder / "images").mkdir(exist_ok=True)
        self.clock = clock
        self.titrant = titrant
        self._titration_rows: list[tuple[float, float]] = []
        self._last_reagent: str | None = None
        if resume:
            self._rebuild_from_journal()
        self._journal = open(self.folder / "journal.jsonl", "a", encoding="utf-8")
        self._titration = self._csv("titration.csv", TITRATION_COLUMNS)
        self._colour = self._csv("colour.csv", COLOUR_COLUMNS)
        self.temperature_probe = None  # set by the runner: a callable giving the latest temperature

    def _rebuild_from_journal(self) -> None:
        """A resumed run: the journal is the truth. Drop a torn last line, and write the data files again
        from it, so that they have neither the duplicate nor the missing row a kill can leave."""
        path = self.folder / "journal.jsonl"
        events = read_journal(self.folder)
        raw = path.read_text(encoding="utf-8") if path.exists() else ""
        if raw and (not raw.endswith("\n") or len(raw.splitlines()) != len(events)):
            write_clean_journal(self.folder, events)  # drop the torn line a kill left
        titration, colour = [], []
        for e in events:
            if e.get("event") == "measurement" and e.get("kind") == "ph" and "total_dispensed_ml" in e:
                titration.append([e["total_dispensed_ml"], e["value"], e.get("pH_first_derivative", ""),
                                  e.get("time_s", e["time"]), e.get("temperature_C", "")])
                self._titration_rows.append((float(e["total_dispensed_ml"]), float(e["value"])))
            elif e.get("event") == "dispense_cancelled" and (e.get("volume_ml") or 0) > 0:
                self._last_reagent = e.get("reagent")  # a cut dose (marked done, or its rest to come) counts
            elif e.get("event") == "action_finished" and e.get("ok", True):
                if e.get("kind") == "dispense":
                    self._last_reagent = e.get("reagent")
                if e.get("kind") == "image" and e.get("vial") is not None and "L" in e:
                    colour.append([e.get("time_s", e["time"]), e["vial"], e["L"], e["a"], e["b"], e["delta_e"]])
        for name, columns, rows in (("titration.csv", TITRATION_COLUMNS, titration),
                                    ("colour.csv", COLOUR_COLUMNS, colour)):
            with open(self.folder / "data" / name, "w", newline="", encoding="utf-8") as fh:
                writer = csv.writer(fh)
                writer.writerow(columns)
                writer.writerows(rows)

    def _csv(self, name: str, columns: list[str]):
        path = self.folder / "data" / name
        new = not path.exists() or path.stat().st_size == 0
        fh = open(path, "a", newline="", encoding="utf-8")
        writer = csv.writer(fh)
        if new:
            writer.writerow(columns)
            fh.flush()
        return fh, writer

    # -- Recorder -----------------------------------------------------------------------------------------
    def node_finished(self, **fields: Any) -> None:
        """Held in the file's buffer until the next ``flush()`` (the runner's, once per tick) or the next
        other event, whichever comes first; nothing else is held back."""
        line = {"time": round(float(self.clock.now()), 6), "event": "node_finished", **fields}
        self.events.append(line)
        if all(type(v) is str for v in fields.values()):  # the usual case: written as json.dumps would
            self._journal.write('{"time": ' + repr(line["time"]) + ', "event": "node_finished"' + "".join(
                ", " + _text(k) + ": " + _text(v) for k, v in fields.items()) + "}\n")
        else:
            self._journal.write(_dumps({k: _plain(v) for k, v in line.items()}) + "\n")

    def flush(self) -> None:
        self._journal.flush()

    def event(self, event: str, **fields: Any) -> None:
        line = {"time": round(float(self.clock.now()), 6), "event": event}
        line.update({k: _plain(v) for k, v in fields.items()})
        self.events.append(line)
        self._journal.write(json.dumps(line, default=str) + "\n")
        self._journal.flush()
        if event.startswith(("action_", "valve_")) or event in ("safe_state", "dispense_cancelled"):
            os.fsync(self._journal.fileno())
        if event == "dispense_cancelled" and (fields.get("volume_ml") or 0) > 0:
            self._last_reagent = fields.get("reagent")  # what a cut dose delivered is titrant too

    def action_finished(self, action_id: str, kind: str, ok: bool = True, **fields: Any) -> None:
        super().action_finished(action_id, kind, ok=ok, **fields)
        if kind == "dispense" and ok:
            self._last_reagent = fields.get("reagent")

    def measurement(self, kind: str, value: float, **fields: Any) -> None:
        """A probe reading. A pH reading is also a titration row: the journal line carries the row's
        fields (so a resumed run can write the file again from the journal), then the row is appended."""
        dispensed = fields.pop("dispensed_ml", {}) or {}
        if kind != "ph" or fields.get("source") in ("condition", "reused"):
            # a condition's check (or a titrate's reuse of a fresh reading) is kept in the journal; the
            # titration has a row per addition (measure)
            super().measurement(kind, value, **fields)
            return
        reagent = fields.pop("titrant", None) or self.titrant or self._last_reagent  # a titrate's read names it
        total = round(float(dispensed.get(reagent, 0.0)) if reagent else 0.0, 4)
        derivative = ""
        if self._titration_rows:
            v0, p0 = self._titration_rows[-1]
            if total > v0:
                derivative = round((value - p0) / (total - v0), 6)
        self._titration_rows.append((total, value))
        temperature = self.temperature_probe() if self.temperature_probe else None
        row = {"total_dispensed_ml": total, "pH_first_derivative": derivative, "titrant": reagent,
               "temperature_C": "" if temperature is None else round(temperature, 3)}
        super().measurement(kind, value, **fields, **row)
        fh, writer = self._titration
        writer.writerow([total, round(value, 4), derivative, round(float(fields.get("time_s", self.clock.now())), 3),
                         row["temperature_C"]])
        fh.flush()

    def motion(self, action_id: str, joint_path, events=(), **fields: Any) -> str | None:
        """``data/motions/NNNN.csv``: the joint path (rad) sent to the arm, a row per waypoint."""
        folder = self.folder / "data" / "motions"
        folder.mkdir(exist_ok=True)
        n = sum(1 for _ in folder.glob("*.csv"))
        rel = Path("data") / "motions" / f"{n:04d}.csv"
        np.savetxt(self.folder / rel, np.asarray(joint_path), delimiter=",", fmt="%.6f",
                   header="q1,q2,q3,q4,q5,q6,q7", comments="")
        self.event("motion_path", action_id=action_id, file=str(rel), rows=len(joint_path),
                   events=[[int(r), a] for r, a in events], **fields)
        return str(rel)

    def image(self, name: str, image, **fields: Any) -> str | None:
        import cv2

        taken = float(fields.get("time_s", self.clock.now()))
        stamp = f"{taken:09.1f}".replace(".", "_")
        where = re.sub(r"[^A-Za-z0-9]+", "-", str(fields.get("action_id", ""))).strip("-")
        rel = Path("images") / f"{name}_{where}_{stamp}s.png"  # the action id keeps two captures apart
        cv2.imwrite(str(self.folder / rel), image)
        if fields.get("vial") is not None and "L" in fields:
            fh, writer = self._colour
            writer.writerow([round(taken, 3), fields["vial"], round(fields["L"], 4),
                             round(fields["a"], 4), round(fields["b"], 4), round(fields["delta_e"], 4)])
            fh.flush()
        return str(rel)

    def close(self) -> None:
        for fh in (self._journal, self._titration[0], self._colour[0]):
            try:
                fh.close()
            except Exception:
                pass


def write_clean_journal(folder, events: list[dict]) -> None:
    """Replace a journal by ``events`` (complete lines only) atomically: a temp file, fsync, rename.
    A kill during it leaves the old journal or the new one, never an empty one."""
    path = Path(folder) / "journal.jsonl"
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        for e in events:
            fh.write(json.dumps(e, default=str) + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def read_journal(folder) -> list[dict]:
    """Every complete line of a run's journal (a torn last line, from a kill, is skipped)."""
    out = []
    path = Path(folder) / "journal.jsonl"
    if not path.exists():
        return out
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        try:
            event = json.loads(line)
        except json.JSONDecodeError:
            continue
        if well_formed(event):  # a line of the wrong shape is skipped like a torn one
            out.append(event)
    return out


def well_formed(event) -> bool:
    """A journal line as the run writes it: an object with a string ``event`` and a finite ``time``."""
    if not isinstance(event, dict) or not isinstance(event.get("event"), str):
        return False
    t = event.get("time", 0.0)
    return isinstance(t, (int, float)) and not isinstance(t, bool) and math.isfinite(t)
