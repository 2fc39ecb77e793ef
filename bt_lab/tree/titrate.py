"""``titrate``: dose a reagent until a pH probe reads the target, each dose computed from the readings.

The node is a loop (``Titrate``, a ``control._Looping`` decorator counting its rounds in
``ctx.rounds[path]``) whose round is a subtree of the ordinary leaves, built here:

    Sequence(memory=True)[read, decide, dose, settle]

- ``read`` (``TitrationRead``, a ``measure``; inside a ``control.Retry`` of ``attempts`` attempts,
  ``settle`` apart, for a probe's dropout): the pH, journaled as a ``measurement`` with its action id and
  ``titrant_ml`` (the reagent's total so far, from the ledger's running figure ``ctx.dispensed_ml``).
  A reading taken since the last world change and at most ``ctx.reading_fresh_s`` ago is reused, as a
  condition reuses it (journaled with ``source: reused``, which makes no second titration row).
- ``decide`` (``_Decide``, internal): within ``target +- tolerance``: the node succeeds; past the target by
  more than the tolerance (overshoot) or with the whole ``total`` used: it fails, with the reason;
  otherwise the next dose is computed by ``next_dose_ml`` (the dose rule, below).
- ``dose`` (``TitrationDose``, a ``dispense``): an ordinary journaled dispense action of the computed
  volume (``action_started`` carries it as ``volume_ml``, with the reading it came from).
- ``settle`` (a ``wait`` of ``settle``): mixing before the next reading.

The dose rule (``next_dose_ml``), on the readings ``(V_i, pH_i)`` of this titration so far:

- the first dose is ``largest_dose`` (nothing is known about the curve yet);
- after that, a damped secant (Newton) step on the measured curve:
  ``dose = damping * (target - pH_n) * (V_n - V_n-1) / (pH_n - pH_n-1)``, never more than twice the
  previous dose (a titration curve steepens towards the equivalence point, so the last secant
  underestimates the slope ahead), and the previous dose again when the last step did not move the pH
  towards the target (the probe's noise in a flat stretch);
- clamped to ``[smallest_dose, largest_dose]`` and to what is left of ``total``.

So doses are ``largest_dose`` on the flat part of the curve and get smaller near the target. The rule is a
pure function of the journaled readings: a resumed run computes the same doses, and each dose is guarded
by its own ``action_finished``, so a finished dose is never given again.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import py_trees
from py_trees.common import Status

from bt_lab.run import events as ev

from . import control
from .leaves import DispenseLeaf, MeasureLeaf, WaitLeaf

__all__ = [
    "DAMPING",
    "GROWTH",
    "Titrate",
    "Titration",
    "TitrationDose",
    "TitrationRead",
    "build",
    "next_dose_ml",
]

#: the default damping of the secant step (a fraction of the step that would reach the target)
DAMPING = 0.15
#: a dose is at most this many times the previous one
GROWTH = 2.0
EPS_ML = 1e-6


def next_dose_ml(readings: list[tuple[float, float]], target: float, largest_ml: float, smallest_ml: float,
                 left_ml: float, damping: float = DAMPING) -> float:
    """The next dose (mL) from the readings ``[(titrant_ml, pH), ...]`` of this titration (the module's
    doc says the rule). ``left_ml`` is what is left of the total; the result is at most that."""
    if not readings:
        raise ValueError("a dose needs at least one reading")
    if len(readings) < 2:
        dose = largest_ml
    else:
        (v0, p0), (v1, p1) = readings[-2], readings[-1]
        last = v1 - v0
        towards = 1.0 if target >= p1 else -1.0
        moved = (p1 - p0) * towards  # how far the last dose moved the pH towards the target
        if last <= EPS_ML or moved <= 0.0:
            dose = last if last > EPS_ML else smallest_ml
        else:
            dose = damping * abs(target - p1) * last / moved
            dose = min(dose, GROWTH * last)
    dose = min(max(dose, smallest_ml), largest_ml)
    return max(0.0, min(dose, left_ml))


@dataclass
class Titration:
    """What one titration knows: its readings ``(titrant_ml, pH)`` in order, the dose it decided last,
    and how it ended (``outcome``: 'within', 'overshoot', 'used up'; ``reason``)."""

    reagent: str
    target: float
    tolerance: float
    largest_ml: float
    smallest_ml: float
    total_ml: float
    damping: float = DAMPING
    readings: list[tuple[float, float]] = field(default_factory=list)
    direction: float = 0.0  # +1: the pH rises towards the target; -1: it falls; 0: not known yet
    dose_ml: float | None = None
    outcome: str | None = None
    reason: str = ""

    def reset(self) -> None:
        self.readings.clear()
        self.direction, self.dose_ml, self.outcome, self.reason = 0.0, None, None, ""

    def read(self, titrant_ml: float, ph: float) -> None:
        self.readings.append((float(titrant_ml), float(ph)))
        if self.direction == 0.0:
            self.direction = 1.0 if ph <= self.target else -1.0

    @property
    def used_ml(self) -> float:
        return self.readings[-1][0] - self.readings[0][0] if self.readings else 0.0

    def decide(self) -> str | None:
        """After a reading: None (dose ``dose_ml`` next) or the outcome."""
        ph = self.readings[-1][1]
        past = (ph - self.target) * self.direction  # > 0: beyond the target
        if abs(ph - self.target) <= self.tolerance + 1e-9:
            self.outcome = "within"
            self.reason = f"pH {ph:.2f} within {self.target:g} +- {self.tolerance:g} after {self.used_ml:.2f} mL"
        elif past > self.tolerance:
            self.outcome = "overshoot"
            self.reason = (f"overshoot: pH {ph:.2f} is past the target {self.target:g} +- {self.tolerance:g} "
                           f"after {self.used_ml:.2f} mL of {self.reagent}")
        elif self.total_ml - self.used_ml <= EPS_ML:
            self.outcome = "used up"
            self.reason = (f"used all {self.total_ml:g} mL of {self.reagent} (total) and pH {ph:.2f} has not "
                           f"reached {self.target:g} +- {self.tolerance:g}")
        else:
            self.dose_ml = next_dose_ml(self.readings, self.target, self.largest_ml, self.smallest_ml,
                                        self.total_ml - self.used_ml, self.damping)
            return None
        return self.outcome


class TitrationRead(MeasureLeaf):
    """The round's pH reading (a ``measure``): a fresh reading is reused; the value, live or journaled
    before a resume, goes to the titration."""

    def __init__(self, spec, ctx, loops, titration: Titration):
        super().__init__(spec, ctx, loops)
        self.titration = titration
        self._reused: float | None = None

    def initialise(self) -> None:
        super().initialise()
        if self._replayed:  # read before the run was resumed: the journaled value and total
            assert self.ctx.replay is not None, "a replayed leaf belongs to a resumed run"
            e = self.ctx.replay.measurements[self.action_id]
            self.titration.read(float(e.get("titrant_ml", 0.0)), float(e["value"]))

    def start(self) -> None:
        last = self.ctx.readings.get(self.probe_name())
        self._reused = None
        if last is not None and last[0] >= self.ctx.last_change \
                and self.ctx.now() - last[0] <= self.ctx.reading_fresh_s:
            self._reused = float(last[1])
            return
        super().start()

    def cancel(self) -> None:
        if self._reused is None:
            super().cancel()

    def work_deadline(self) -> float | None:
        return None if self._reused is not None else super().work_deadline()

    def _titrant_ml(self) -> float:
        return float(self.ctx.dispensed_ml.get(self.titration.reagent, 0.0))

    def poll(self) -> Status:
        if self._reused is not None:
            probe = self.bench.lab.probes[self.probe_name()]
            t, value = self.ctx.readings[self.probe_name()]
            self.ctx.recorder.measurement(probe.kind, value, probe=self.probe_name(), time_s=t, source="reused",
                                          titrant_ml=self._titrant_ml(), action_id=self.action_id)
            self.titration.read(self._titrant_ml(), value)
            return Status.SUCCESS
        reading = self.reading()
        if reading is None:
            return Status.RUNNING
        probe = self.bench.lab.probes[self.probe_name()]
        self.ctx.recorder.measurement(probe.kind, float(reading.value), probe=self.probe_name(),
                                      unit=reading.unit, time_s=reading.time_s,
                                      dispensed_ml=dict(self.ctx.dispensed_ml), titrant=self.titration.reagent,
                                      titrant_ml=self._titrant_ml(), action_id=self.action_id)
        self.titration.read(self._titrant_ml(), float(reading.value))
        self.feedback_message = f"pH {float(reading.value):.2f}"
        return Status.SUCCESS


class TitrationDose(DispenseLeaf):
    """The round's dose: a ``dispense`` of the volume the titration computed from its readings."""

    def __init__(self, spec, ctx, loops, titration: Titration):
        super().__init__(spec, ctx, loops)
        self.titration = titration

    def requested_volume_ml(self) -> float:
        if self.titration.dose_ml is None:
            raise RuntimeError("no dose was computed")  # (decide runs first: a bug, not bad input)
        return float(self.titration.dose_ml)

    def started_fields(self) -> dict:
        t = self.titration
        return {"computed": True, "ph": round(t.readings[-1][1], 4), "target_ph": t.target,
                "titration_used_ml": round(t.used_ml, 6)}

    def start(self) -> None:
        super().start()
        # the console logs a leaf by its name as it starts: the name carries the computed volume
        self.name = f"dose {self.volume_ml:.2f} mL {self.reagent}"
        self.feedback_message = f"{self.volume_ml:.2f} mL {self.reagent}"


class _Decide(control.Internal, py_trees.behaviour.Behaviour):
    """SUCCESS: dose next; FAILURE: the titration ended (``Titration.outcome`` says how)."""

    def __init__(self, titration: Titration):
        super().__init__(name="decide the dose")
        self.titration = titration

    def update(self) -> Status:
        outcome = self.titration.decide()
        self.feedback_message = self.titration.reason if outcome else f"dose {self.titration.dose_ml:.3f} mL"
        return Status.SUCCESS if outcome is None else Status.FAILURE


class Titrate(control._Looping):
    """Rounds of ``[read, decide, dose, settle]`` (the module's doc) until the pH is within the target's
    tolerance (SUCCESS), past it (FAILURE, overshoot), or the total is used (FAILURE)."""

    def __init__(self, name, child, ctx, path: str, titration: Titration):
        super().__init__(name, child, ctx, path)
        self.titration = titration
        self.reason: str | None = None

    def initialise(self) -> None:
        super().initialise()
        self.titration.reset()
        self.reason = None

    def update(self) -> Status:
        status = self.decorated.status
        self._between = False
        if status == Status.RUNNING:
            return Status.RUNNING
        if status == Status.SUCCESS:  # a dose went in and settled: read again
            self.set_round(self.round + 1)
            self._between = True
            self.feedback_message = f"round {self.round + 1}: {self.titration.used_ml:.2f} mL so far"
            return Status.RUNNING
        t = self.titration
        if t.outcome == "within":
            self.feedback_message = t.reason
            self.ctx.recorder.emit(ev.TitrationFinished(path=self.path, status="SUCCESS", reason=t.reason,
                                    ph=t.readings[-1][1], used_ml=round(t.used_ml, 6), rounds=self.round + 1))
            return Status.SUCCESS
        reason = t.reason if t.outcome else f"round {self.round + 1} failed: {control.deepest_reason(self.decorated)}"
        self.reason = self.feedback_message = reason
        self.ctx.recorder.emit(ev.TitrationFinished(path=self.path, status="FAILURE", reason=reason,
                                used_ml=round(t.used_ml, 6), rounds=self.round + 1))
        return Status.FAILURE


def _part(spec, part: str, type_: str, name: str, **params):
    """The NodeSpec of one leaf of the round (a measure, dispense or wait at ``<path>/<part>``)."""
    return dataclasses.replace(spec, type=type_, kind="action", params=params, children=(), name=name,
                               path=f"{spec.path}/{part}", label=None, subtree=None, call_site=None)


def build(spec, ctx, loops, build_child):
    """The ``titrate`` record's factory: the loop and its round (the module's doc)."""
    p = spec.params
    titration = Titration(reagent=p["reagent"], target=float(p["target"]), tolerance=float(p["tolerance"]),
                          largest_ml=float(p["largest_dose"]), smallest_ml=float(p["smallest_dose"]),
                          total_ml=float(p["total"]), damping=float(p.get("damping") or DAMPING))
    inside = tuple(loops) + (spec.path,)
    settle = float(p.get("settle") or 0.0)
    attempts = int(p.get("attempts") or 1)
    retried = attempts > 1  # the read's attempts are a loop round of their own (a probe's dropout)
    read = TitrationRead(_part(spec, "read", "measure", f"read {p['probe']}", probe=p["probe"]),
                         ctx, inside + ((f"{spec.path}/read",) if retried else ()), titration)
    reading = control.Retry(f"read {p['probe']} (x{attempts})", read, ctx, f"{spec.path}/read", attempts,
                            settle) if retried else read
    dose = TitrationDose(_part(spec, "dose", "dispense", f"dose {p['reagent']}", reagent=p["reagent"],
                               volume=None), ctx, inside, titration)
    wait = WaitLeaf(_part(spec, "settle", "wait", f"settle {settle:g} s", duration=settle), ctx, inside)
    round_ = py_trees.composites.Sequence("round", memory=True,
                                          children=[reading, _Decide(titration), dose, wait])
    return Titrate(spec.name, round_, ctx, spec.path, titration)

