"""Every millilitre accounted for: the one function that turns a journal into volumes.

The journal says what each dose delivered, in three kinds of event:

- ``action_finished`` of a ``dispense`` with ``ok: true``: ``volume_ml`` is what that dose delivered
  (the dispenser's flow model over the openings it made);
- ``dispense_cancelled``: a dose cut short (an abort, a failure, a lost board, a kill found on resuming):
  ``volume_ml`` delivered before the valve closed, ``estimated: true`` when the valve's state was not
  confirmed: a close that could not be sent (a lost board) counts the model's figure up to then, an
  upper bound; a dose the process died in counts every opening the board confirmed in full (the board
  ends an opening itself) and names in ``unconfirmed_ml`` an opening that was sent and never confirmed
  (it may or may not have flowed);
- ``interrupted_marked_done`` (``resume --interrupted done``): the operator says the cut dose is over. It
  adds only its ``assumed_ml``: what it delivered is already counted by its ``dispense_cancelled``, but an
  opening that was sent and never confirmed when the run died (``unconfirmed_ml``) is not, and the
  operator's ``done`` says the dose ran, so that opening ran too. (A journal written before valve events
  existed has no cut volume: there the marked dose counts as asked.)

``valve_open`` / ``valve_opened`` / ``valve_closed`` events record every opening sent to a valve (before it
is sent), the board's confirmation of it, and every closing, with their clock times, the dose's fill at
its start and the model's cumulative volume (``before_ml``/``up_to_ml``: before this opening and if it
runs to its end; ``delivered_ml``: when it was closed), so a dose killed at any moment can be rebuilt
(``cut_bounds``: exact but for an opening sent and not confirmed, which gives a range).

``dispensed(events)`` gives the totals per reagent; the run's ``summary.json``, its report, the live
``RunContext.dispensed_ml`` of a resumed run (hence the titration CSV's volume column) all come from it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from bt_lab.run import events as ev
from bt_lab.run.events import ABSENT

__all__ = ["dispensed", "cut_bounds", "cut_estimate", "delivered_for", "requested_for"]


def _num(x) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _typed(events: Iterable) -> list[ev.Event]:
    """The events as types (``events.parse``: journal dicts or events); a line of the wrong shape is
    skipped, as the journal's reader skips it."""
    out = []
    for e in events:
        try:
            out.append(ev.parse(e))
        except ev.EventError:
            continue
    return out


def _is_dose(e: ev.Event) -> bool:
    """A dose that finished: its ``volume_ml`` is what it delivered."""
    return isinstance(e, ev.ActionFinished) and e.kind == "dispense" and bool(e.ok)


def dispensed(events) -> tuple[dict[str, float], dict[str, int]]:
    """mL per reagent and the number of doses (finished, cut or marked done) per reagent."""
    totals: dict[str, float] = {}
    doses: dict[str, int] = {}
    started: dict[str, ev.ActionStarted] = {}
    cut_ids: set[str] = set()
    counted_dose: set[tuple] = set()
    for e in _typed(events):
        if isinstance(e, ev.ActionStarted):
            if e.kind == "dispense":
                started.setdefault(str(e.action_id), e)
            continue
        if not isinstance(e, (ev.ActionFinished, ev.DispenseCancelled, ev.InterruptedMarkedDone)):
            continue
        aid = str(e.action_id)
        reagent = e.reagent or None
        volume = _num(e.volume_ml)
        if isinstance(e, ev.ActionFinished):
            if not _is_dose(e):
                continue
        elif isinstance(e, ev.DispenseCancelled):
            cut_ids.add(aid)
            if volume is None or volume <= 0:
                continue
        else:  # interrupted_marked_done
            if e.kind != "dispense":
                continue
            start = started.get(aid)
            if e.delivered_ml is not ABSENT or aid in cut_ids:
                # its cut volume is counted already; an unconfirmed opening the operator says ran is not
                volume = _num(e.assumed_ml) or 0.0
            else:  # a journal from before valve events: the dose counts as asked
                volume = _num(e.volume_ml if e.volume_ml is not ABSENT else
                              (start.volume_ml if start is not None else None))
            reagent = reagent or (start.reagent if start is not None else None) or None
        if reagent is None or volume is None:
            continue
        totals[reagent] = totals.get(reagent, 0.0) + volume
        if (reagent, aid) not in counted_dose:  # a dose is one dose however many cuts and resumes it took
            doses[reagent] = doses.get(reagent, 0) + 1
            counted_dose.add((reagent, aid))
    return totals, doses


def delivered_for(events, action_id: str) -> float:
    """What the doses of one action delivered so far (finished and cut), mL."""
    total = 0.0
    for e in _typed(events):
        if (_is_dose(e) or isinstance(e, ev.DispenseCancelled)) and str(e.get("action_id")) == action_id:
            total += _num(e.get("volume_ml")) or 0.0
    return total


def requested_for(events, action_id: str) -> float | None:
    """The volume the protocol asks of a dispense action (its node's volume), mL."""
    for e in _typed(events):
        if isinstance(e, ev.ActionStarted) and str(e.action_id) == action_id:
            return _num(e.requested_ml if e.requested_ml is not ABSENT else e.volume_ml)
    return None


def cut_bounds(events, action_id: str) -> tuple[float, float] | None:
    """What a dose that never finished delivered in its last attempt, as (least, most) mL, rebuilt from
    its valve events: the last closing's figure; an opening the board confirmed (``valve_opened``) counts
    in full (the board ends it itself); an opening that was sent and not confirmed (the run died in
    between) may or may not have happened: least without it, most with it. None without valve events."""
    last_open: ev.ValveOpen | None = None
    closed = None
    confirmed = False
    attempt = False
    for e in _typed(events):
        if str(e.get("action_id")) != action_id:
            continue
        if isinstance(e, ev.ActionStarted):
            last_open, closed, confirmed, attempt = None, None, False, True
        elif not attempt:
            continue
        elif isinstance(e, ev.ValveOpen):
            last_open, closed, confirmed = e, None, False
        elif isinstance(e, ev.ValveOpened):
            confirmed = True
        elif isinstance(e, ev.ValveClosed):
            closed = _num(e.delivered_ml)
        elif isinstance(e, (ev.DispenseCancelled, ev.ActionFinished)):
            last_open, closed, attempt = None, None, False  # that attempt's volume is journaled already
    if closed is not None:
        return closed, closed
    if last_open is None:
        return None
    most = _num(last_open.up_to_ml)
    if most is None:
        return None
    least = most if confirmed else (_num(last_open.before_ml) or 0.0)
    return least, most


def cut_estimate(events, action_id: str) -> float | None:
    """What a dose that never finished surely delivered in its last attempt (``cut_bounds``' least)."""
    bounds = cut_bounds(events, action_id)
    return None if bounds is None else bounds[0]
