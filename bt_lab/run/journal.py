"""The run folder: an append-only journal, and the data files that follow it.

``JournalRecorder`` implements the leaves' ``Recorder``:
- ``journal.jsonl``: one JSON object per line, each with ``time`` (the run's clock, s) and ``event``: every
  event is a type of ``run.events`` (the journal's schema), written by ``emit`` at the instruments'
  resolution, appended and flushed (and fsync'd for the ``DURABLE`` ones: actions, valves, a cut dose, the
  safe state) as it happens, so a killed run loses nothing; the ``node_finished`` lines (hundreds a tick on
  a big tree) are held and written once a tick, before any other event, and not kept in ``events``;
- then the event is published to the recorder's subscribers (``Recorder.subscribe``). The data files are
  such subscribers (``run.datafiles``): ``data/titration.csv`` and ``data/colour.csv``; the images are in
  ``images/``, the motions' joint paths in ``data/motions/``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from bt_lab.config.located import Problem
from bt_lab.tree.context import NodeLine, Recorder

from . import events as ev
from .datafiles import COLOUR_COLUMNS, TITRATION_COLUMNS, ColourFile, Titration, TitrationFile

__all__ = ["JournalRecorder", "read_journal", "read_journal_checked", "read_events", "write_clean_journal",
           "image_name", "TITRATION_COLUMNS", "COLOUR_COLUMNS"]


_text = json.encoder.encode_basestring_ascii  # a str as json.dumps writes it


def image_name(name: str, taken_s: float, taken: Callable[[str], bool] = lambda _: False) -> str:
    """An image's file name, as docs/runs.md gives it: ``<name>_<run clock>s.png``, the clock's seconds
    zero-padded to 7 digits and its tenth after an ``_`` (``vial_a_0003612_8s.png``), so a folder's
    images sort by vial, then by time. A name ``taken`` already (two captures of one name within 0.1 s)
    gets ``_2``, ``_3``, ... before ``.png``. Anything but letters, digits and ``._-`` in ``name``
    becomes ``-``."""
    stem = re.sub(r"[^A-Za-z0-9._-]+", "-", str(name)).strip("-") or "image"
    base = f"{stem}_" + f"{float(taken_s):09.1f}".replace(".", "_") + "s"
    candidate, n = base + ".png", 1
    while taken(candidate):
        n += 1
        candidate = f"{base}_{n}.png"
    return candidate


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
        self.titration = Titration(titrant)
        # set by the runner: a callable giving the latest temperature
        self.temperature_probe: Callable[[], float | None] | None = None
        self._titration = TitrationFile(self.folder, self.titration, fresh=resume)
        self._colour = ColourFile(self.folder, fresh=resume)
        if resume:
            self._rebuild_from_journal()
        self._journal = open(self.folder / "journal.jsonl", "a", encoding="utf-8")
        self._pending: list[str] = []  # node_finished lines held back until the next flush or event
        self._now: float | None = None  # the clock time of the last node line, and its text
        self._t = 0.0
        self._t_text = ""
        self.subscribe(self._titration, only=TitrationFile.EVENTS)
        self.subscribe(self._colour, only=ColourFile.EVENTS)

    @property
    def titrant(self) -> str | None:
        return self.titration.titrant

    def _rebuild_from_journal(self) -> None:
        """A resumed run: the journal is the truth. Drop a torn last line, and write the data files again
        from it (its events handed to them in order), so that they have neither the duplicate nor the
        missing row a kill can leave."""
        path = self.folder / "journal.jsonl"
        lines = read_journal(self.folder)
        raw = path.read_text(encoding="utf-8") if path.exists() else ""
        if raw and (not raw.endswith("\n") or len(raw.splitlines()) != len(lines)):
            write_clean_journal(self.folder, lines)  # drop the torn line a kill left
        for line in lines:
            e = ev.parse(line)
            self._titration(e)
            self._colour(e)

    # -- Recorder -----------------------------------------------------------------------------------------
    def node_finished(self, **fields: Any) -> None:
        """Held back until the next ``flush()`` (the runner's, once per tick) or the next other event,
        whichever comes first; nothing else is held back. Written straight as text in the usual case
        (every field a str), so a tree of hundreds of nodes costs little a tick; the typed event is built
        only when a subscriber takes ``node_finished`` events. Not kept in ``events`` (the journal file
        has them: a tree of 500 nodes would keep 500 dicts a tick in memory for nobody)."""
        if all(type(v) is str for v in fields.values()):  # the usual case: written as json.dumps would
            t = round(float(self.clock.now()), 3)
            self._held(t, '{"time": ' + repr(t) + ', "event": "node_finished"' + "".join(
                ", " + _text(k) + ": " + _text(v) for k, v in fields.items()) + "}\n",
                {"time": t, "event": "node_finished", **fields})
        else:
            self.emit(ev.build("node_finished", **fields))

    def node_finished_line(self, line: NodeLine, node_id: str, status: str, reason: str = "") -> None:
        """The journal visitor's line (``tree.replay.NodeJournal``): the node's fields are ``line``'s text,
        made once; only the time, the id, the status and the reason are written each time."""
        now = self.clock.now()
        if now != self._now:  # the clock stands during a tick: its text is made once
            self._now, self._t = now, round(float(now), 3)
            self._t_text = '{"time": ' + repr(self._t) + ', "event": "node_finished", "node_id": '
        if reason:
            reason = str(reason)
            self._pending.append(self._t_text + _text(node_id) + line.text + ', "status": "' + status
                                 + '", "reason": ' + _text(reason) + "}\n")
        else:
            self._pending.append(self._t_text + _text(node_id) + line.text + ', "status": "' + status + '"}\n')
        if self._wants_nodes:
            event = ev.NodeFinished(time=self._t, node_id=node_id, path=line.path, node=line.node, name=line.name,
                                    status=status)
            self.publish(dataclasses.replace(event, reason=reason) if reason else event)

    def _held(self, t: float, text: str, line: dict) -> None:
        self._pending.append(text)
        if self._wants_nodes:
            self.publish(ev.parse(line))

    def _write_held(self) -> None:
        if self._pending:
            self._journal.write("".join(self._pending))
            self._pending.clear()

    def flush(self) -> None:
        self._write_held()  # one write a tick for the node lines
        self._journal.flush()

    def emit(self, event: ev.Event) -> ev.Event:
        """Write ``event`` (stamped with the clock's time unless it has one, at the instruments'
        resolution) as the journal's next line, then publish it; returns it as written."""
        event = ev.at_resolution(event, time=float(self.clock.now()) if event.time is None else None)
        line = event.to_json()
        self._write_held()  # the node lines before it stay before it
        self._journal.write(json.dumps(line, default=str) + "\n")
        self._journal.flush()
        if event.DURABLE:
            os.fsync(self._journal.fileno())
        self.events.append(line)
        self.publish(event)
        return event

    def measurement(self, kind: str, value: float, **fields: Any) -> None:
        """A probe reading. A pH reading of a ``measure`` is also a titration row: the journal line carries
        the row's fields (``Titration.row_fields``), so a resumed run can write the file again from it."""
        dispensed = fields.pop("dispensed_ml", {}) or {}
        if kind != "ph" or fields.get("source") in ("condition", "reused"):
            # a condition's check (or a titrate's reuse of a fresh reading) is kept in the journal; the
            # titration has a row per addition (measure)
            super().measurement(kind, value, **fields)
            return
        titrant = fields.pop("titrant", None)  # a titrate's reading names its titrant
        temperature = self.temperature_probe() if self.temperature_probe else None
        row = self.titration.row_fields(value, dispensed, temperature, titrant=titrant)
        super().measurement(kind, value, **fields, **row)

    def motion(self, action_id: str, joint_path, events=(), **fields: Any) -> str | None:
        """``data/motions/NNNN.csv``: the joint path (rad) sent to the arm, a row per waypoint."""
        folder = self.folder / "data" / "motions"
        folder.mkdir(exist_ok=True)
        n = sum(1 for _ in folder.glob("*.csv"))
        rel = Path("data") / "motions" / f"{n:04d}.csv"
        np.savetxt(self.folder / rel, np.asarray(joint_path), delimiter=",", fmt="%.6f",
                   header="q1,q2,q3,q4,q5,q6,q7", comments="")
        self.emit(ev.MotionPath(action_id=action_id, file=str(rel), rows=len(joint_path),
                                events=[[int(r), a] for r, a in events], **fields))
        return str(rel)

    def image(self, name: str, image, **fields: Any) -> str | None:
        """``images/<name>_<time>s.png`` (``image_name``); the colour row follows from the image's
        ``action_finished``."""
        import cv2

        taken = float(fields.get("time_s", self.clock.now()))
        rel = Path("images") / image_name(name, taken, lambda f: (self.folder / "images" / f).exists())
        cv2.imwrite(str(self.folder / rel), image)
        return str(rel)

    def close(self) -> None:
        try:
            self._write_held()
        except Exception:
            pass
        for f in (self._journal, self._titration, self._colour):
            try:
                f.close()
            except Exception:
                pass


def write_clean_journal(folder, events: list) -> None:
    """Replace a journal by ``events`` (complete lines: dicts or ``run.events`` events) atomically: a temp
    file, fsync, rename. A kill during it leaves the old journal or the new one, never an empty one."""
    path = Path(folder) / "journal.jsonl"
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        for e in events:
            line = ev.at_resolution(e).to_json() if isinstance(e, ev.Event) else e
            fh.write(json.dumps(line, default=str) + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def read_events(folder) -> list[ev.Event]:
    """Every complete line of a run's journal as its typed event (``events.parse``); a torn last line
    and a line of the wrong shape are skipped."""
    return [ev.parse(line) for line in read_journal(folder)]


def read_journal(folder) -> list[dict]:
    """Every complete line of a run's journal as its dict (a torn last line, from a kill, is skipped, and
    so is a line of the wrong shape: one ``events.parse`` refuses)."""
    return read_journal_checked(folder)[0]


def read_journal_checked(folder) -> tuple[list[dict], list[Problem]]:
    """``read_journal``'s lines, and the lines but the last that it skipped, each a located problem
    (``journal.jsonl:LINE:1``), in one read. A kill tears only the last line; a bad line before it is a
    hand edit or a damaged file, and a resume that skipped it would lose it (and could do again what it
    recorded)."""
    out: list[dict] = []
    problems: list[Problem] = []
    path = Path(folder) / "journal.jsonl"
    if not path.exists():
        return out, problems
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    for n, line in enumerate(lines, start=1):
        try:
            event = json.loads(line)
            ev.parse(event)
        except (json.JSONDecodeError, ev.EventError) as exc:
            if n < len(lines):
                why = exc if isinstance(exc, ev.EventError) else f"not JSON: {exc}"
                problems.append(Problem(str(path), n, 1, f"not a journal event ({why}); only the last line "
                                        "can be torn by a kill: mend or remove this line, then resume again"))
            continue
        out.append(event)
    return out, problems


