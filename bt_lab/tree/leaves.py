"""The leaves of a protocol tree: skills, device actions and conditions, as py_trees behaviours.

Every leaf follows one rule: ``initialise()`` starts the work (a motion, a dispense, a probe request),
``update()`` polls it and returns at once, ``terminate(INVALID)`` cancels it and leaves the device safe.
A leaf never sleeps. It catches its own exceptions: an error becomes FAILURE with a reason (the planner's
failure, the device's error), recorded in ``feedback_message`` and sent to the recorder.

``next_deadline()`` tells the runner when a RUNNING leaf next needs a tick (the end of a wait, the
closing of a valve, the arrival of a probe reading), so that a simulated clock can jump there.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import py_trees
from py_trees.common import Status

from bt_lab.config.grasp import expected_grasp_width_m
from bt_lab.run import events as ev

from . import registry
from .context import RunContext

if TYPE_CHECKING:
    from threading import Thread

    from bt_lab.drivers.bench import Arm, Bench

__all__ = [
    "BenchLeaf",
    "SkillLeaf",
    "DispenseLeaf",
    "RelayLeaf",
    "CaptureLeaf",
    "WaitLeaf",
    "MeasureLeaf",
    "ElapsedCondition",
    "ThresholdCondition",
    "ColourChanged",
    "plan_skill",
    "skill_of",
]

#: the dispenser's valve events (``Dispenser.on_valve``'s names) as the journal's types
VALVE_EVENTS: dict[str, type[ev.ValveOpen | ev.ValveOpened | ev.ValveClosed]] = {
    "valve_open": ev.ValveOpen, "valve_opened": ev.ValveOpened, "valve_closed": ev.ValveClosed}


def _describe(exc: BaseException) -> str:
    text = str(exc) or exc.__class__.__name__
    return text if exc.__class__.__name__ in text else f"{exc.__class__.__name__}: {text}"


class BenchLeaf(py_trees.behaviour.Behaviour):
    """A leaf bound to a node of the protocol (``spec``) and to the run (``ctx``).

    Subclasses implement ``start()`` (called from ``initialise``), ``poll() -> Status`` (from
    ``update``) and ``cancel()`` (from ``terminate`` when interrupted). ``loops`` are the paths of the
    loop nodes around this leaf, for its ``action_id``."""

    #: what the leaf's action is (``motion``, ``dispense``, ``relay``, ``image``; the ``kind`` of its
    #: action lines in the journal), or None for a leaf that changes nothing in the world. Not ``kind``:
    #: ``spec.kind`` is the node type's (composite, decorator, action, condition, skill) and a probe's
    #: ``kind`` is what it reads (ph, temperature).
    action_kind: str | None = None

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "kind" in vars(cls) and cls.action_kind is None:
            # a leaf written before the name moved: refused where its module is imported (a plugin's is
            # at validate), not hours into a run when it first acts
            raise TypeError(f"{cls.__name__} sets kind = {vars(cls)['kind']!r}, which bt-lab does not read on a "
                            f"leaf: a leaf's action is action_kind (write action_kind = {vars(cls)['kind']!r})")

    def __init__(self, spec, ctx: RunContext, loops: tuple[str, ...] = ()):
        super().__init__(name=spec.name)
        self.spec = spec
        self.ctx = ctx
        self.loops = loops
        self.reason: str | None = None
        self._error: str | None = None
        self._action_open = False
        self._replayed = False
        self._deferred = False
        self._spills_seen: int | None = None  # the bench's spill count when the action started

    # -- py_trees hooks -----------------------------------------------------------------------------------
    def initialise(self) -> None:
        self.reason = None
        self._error = None
        self._replayed = False
        self._deferred = False
        self.feedback_message = ""
        if self.already_done():
            self._replayed = True
            self.feedback_message = "done before the run was resumed"
            return
        if self.action_kind is not None and self.ctx.pausing:
            self._deferred = True  # a pause was asked for: start no new action until it is lifted
            self.feedback_message = "paused"
            return
        self._begin()

    def _begin(self) -> None:
        try:
            self.start()
        except Exception as exc:  # a leaf turns every error into FAILURE with its reason
            self._error = _describe(exc)

    def already_done(self) -> bool:
        """Whether a resumed run finished this action before (then it is not done again)."""
        replay = self.ctx.replay
        return bool(replay is not None and self.action_kind is not None and replay.finished_ok(self.action_id))

    def update(self) -> Status:
        if self._replayed:
            return Status.SUCCESS
        if self._deferred:
            if self.ctx.pausing:
                return Status.RUNNING
            self._deferred = False
            self.feedback_message = ""
            self._begin()
        if self._error is not None:
            return self.fail(self._error)
        try:
            return self.poll()
        except Exception as exc:
            return self.fail(_describe(exc))

    def terminate(self, new_status: Status) -> None:
        if new_status == Status.INVALID and self.status == Status.RUNNING and not self._deferred:
            try:
                self.cancel()
            except Exception as exc:
                self.ctx.recorder.emit(ev.CancelFailed(path=self.spec.path, reason=_describe(exc)))
            if self._action_open:
                self.finish_action(ok=False, reason="interrupted", **self.cut_fields())

    # -- to implement -------------------------------------------------------------------------------------
    def start(self) -> None:
        pass

    def poll(self) -> Status:
        return Status.SUCCESS

    def cancel(self) -> None:
        pass

    def next_deadline(self) -> float | None:
        """When the leaf next needs a tick (``context.HasDeadline``): its work's deadline, none while it has
        not started its work (deferred by a pause, or done before a resume)."""
        if self._replayed or self._deferred:
            return None
        return self.work_deadline()

    def work_deadline(self) -> float | None:
        """To implement: when the work under way next needs a poll (None: no deadline)."""
        return None

    def cut_fields(self) -> dict:
        """Fields for the ``action_finished`` of an action cut short (a dose: what it delivered)."""
        return {}

    def waiting_on_wall(self) -> bool:
        """Whether the leaf waits on work that takes real time (a worker thread), not on the clock."""
        return False

    # -- helpers ------------------------------------------------------------------------------------------
    @property
    def action_id(self) -> str:
        return self.ctx.action_id(self.spec.path, self.loops)

    def start_action(self, **fields: Any) -> None:
        kind = self._acting_kind()
        self._spills_seen = len(self.bench.spills())
        fields, own = self._own_fields("action_started", fields)
        self.ctx.recorder.action_started(self.action_id, kind, path=self.spec.path, own=own, **fields)
        self._action_open = True
        self.ctx.last_change = self.ctx.now()

    def finish_action(self, ok: bool = True, **fields: Any) -> None:
        kind = self._acting_kind()
        self._action_open = False
        self.ctx.last_change = self.ctx.now()
        fields, own = self._own_fields("action_finished", fields)
        self.ctx.recorder.action_finished(self.action_id, kind, ok=ok, path=self.spec.path, own=own, **fields)

    def _acting_kind(self) -> str:
        if self.action_kind is None:
            raise TypeError(f"{type(self).__name__} acts (start_action) but names no action_kind: set it on the "
                            "class (e.g. action_kind = \"relay\"), so the action is journaled with a stable id "
                            "and a resumed run does not do it twice")
        return self.action_kind

    def _own_fields(self, event: str, fields: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any] | None]:
        """A user node type's fields the journal's schema lacks (a plugin's record of its action) go on the
        line as they are; a built-in leaf's must all be the schema's (a typo raises ``events.EventError``)."""
        if self.spec.type in registry.BUILT_IN:
            return fields, None
        names = ev.fields_of(event)
        return ({k: v for k, v in fields.items() if k in names},
                {k: v for k, v in fields.items() if k not in names} or None)

    def spilled(self) -> str | None:
        """Journal the spills (an overflow, liquid with nothing under it) a simulated world saw during
        this action, one ``spill`` event each; returns the failure reason, None when nothing spilled.
        (``Bench.spills``: a real bench has no such sensor and sees none.)"""
        spills = list(self.bench.spills())
        new = spills[len(spills) if self._spills_seen is None else self._spills_seen:]
        self._spills_seen = len(spills)
        for sp in new:
            self.ctx.recorder.emit(ev.Spill(action_id=self.action_id, path=self.spec.path, source=sp.source,
                                    reason=sp.reason, contents_ml={k: round(v, 6) for k, v in sp.contents.items()},
                                    volume_ml=round(sum(sp.contents.values()), 6), at_s=sp.time_s))
        if not new:
            return None
        total = sum(sum(sp.contents.values()) for sp in new)
        return f"spilled {total:.1f} mL: " + "; ".join(f"{sp.reason} at {sp.source}" for sp in new[:3])

    def fail(self, reason: str) -> Status:
        self.reason = reason
        self.feedback_message = reason
        if self._action_open:
            try:  # an action that fails halfway leaves its device safe (a valve closed, the arm stopped)
                self.cancel()
            except Exception as exc:
                self.ctx.recorder.emit(ev.CancelFailed(path=self.spec.path, reason=_describe(exc)))
            self.finish_action(ok=False, reason=reason, **self.cut_fields())
        self.ctx.recorder.emit(ev.LeafFailed(path=self.spec.path, node=self.spec.type, reason=reason))
        return Status.FAILURE

    @property
    def bench(self) -> Bench:
        return self.ctx.bench


# ---------------------------------------------------------------------------------------------------------
# Skills


def skill_of(spec) -> str:
    """The library skill a skill node uses: its ``skill``, else the one named like its type."""
    return spec.params.get("skill") or spec.type


def plan_skill(skills, panda, lab, spec, q_start):
    """The motion of the skill node ``spec`` from joints ``q_start``: its library skill applied to the lab
    object it names, at that object's pose today (the leaf at run time and pre-flight both plan so)."""
    name, obj = skill_of(spec), spec.params.get("object")
    skill = skills[name]
    if len(skill.object_order) != 1:
        raise ValueError(f"skill {name!r} involves {', '.join(skill.object_order)}; a leaf names one object ({obj})")
    return skill.plan(panda, q_start, {skill.object_order[0]: lab.objects[obj].pose})


class SkillLeaf(BenchLeaf):
    """A learned skill (pick, place, pour, predispense, postdispense, stirrer, view) for a lab object.

    ``initialise`` takes the pre-flight plan if one was made for this leaf from where the arm now is,
    else plans from the arm's current joints; then starts the motion with the plan's gripper events.
    SUCCESS when the motion ended; FAILURE with the planner's reason or the arm's."""

    action_kind = "motion"

    def __init__(self, spec, ctx, loops=()):
        super().__init__(spec, ctx, loops)
        self.skill_name = skill_of(spec)
        self.object = spec.params.get("object")
        self.plan = None

    def make_plan(self, q_start):
        return plan_skill(self.ctx.skills, self.ctx.panda, self.bench.lab, self.spec, q_start)

    @property
    def robot(self) -> Arm:
        robot = self.bench.robot
        if robot is None:
            raise RuntimeError(f"{self.skill_name} needs an arm, and the lab has none")
        return robot

    def start(self) -> None:
        robot = self.robot
        q = robot.q()
        plan = self.ctx.plans.get(self.spec.path)
        replanned = plan is None or not plan.success or np.abs(plan.joint_path[0] - q).max() > 1e-6
        if plan is None or replanned:
            plan = self.make_plan(q)
        self.plan = plan
        if not plan.success:
            raise RuntimeError(f"cannot plan {self.skill_name} at {self.object}: {plan.failure}: {plan.message}")
        if replanned and self.ctx.geometry_guard is not None:  # the pre-flight's check, from where the arm is
            refusal = self.ctx.geometry_guard(self.spec.path, plan, self.object)
            if refusal:
                raise RuntimeError(f"{self.skill_name} at {self.object} re-planned from where the arm is "
                                   f"{refusal}")
        self.start_action(skill=self.skill_name, object=self.object, rows=len(plan.joint_path),
                          rmrc_steps=plan.iterations, deviation_m=plan.max_deviation_m,
                          deviation_chord=plan.max_deviation_chord)
        self.ctx.recorder.motion(self.action_id, plan.joint_path, plan.events, skill=self.skill_name,
                                 object=self.object)
        if any(action == "close" for _, action in plan.events):
            # A close that ends much narrower than the thing's grasp width missed it (bt_lab.config.grasp).
            robot.expect_grasp(expected_grasp_width_m(self.bench.lab, self.object))
        robot.start(plan.joint_path, plan.events)

    def poll(self) -> Status:
        status = self.robot.poll()
        if status.running:
            return Status.RUNNING
        if status.done:
            self.finish_action(skill=self.skill_name, object=self.object,
                               q_end=np.asarray(self.robot.q()).round(6).tolist())
            spill = self.spilled()
            return Status.SUCCESS if spill is None else self.fail(f"{self.skill_name} at {self.object}: {spill}")
        return self.fail(f"{self.skill_name} at {self.object}: the arm reported {status.reason}")

    def cancel(self) -> None:
        self.robot.stop()

    def work_deadline(self) -> float | None:
        return self.robot.next_deadline()


# ---------------------------------------------------------------------------------------------------------
# Device actions


class DispenseLeaf(BenchLeaf):
    """Delivers ``volume`` mL of ``reagent``: opens its valve in ``initialise``, SUCCESS once the dose is
    done and the valve confirmed closed; an interrupted dose closes the valve.

    Every opening and closing sent to the valve is journaled (``valve_open``/``valve_closed``, see
    ``tree.ledger``). A dose cut short journals ``dispense_cancelled`` with what it delivered, marked
    ``estimated`` when the valve could not be confirmed closed (a lost board). A resumed run told to
    deliver ``rest`` of a cut dose (``replay.rest``) asks only for the missing volume."""

    action_kind = "dispense"

    def start(self) -> None:
        self.reagent = self.spec.params["reagent"]
        self.requested_ml = self.requested_volume_ml()
        self.volume_ml = self.requested_ml
        replay = self.ctx.replay
        rest = replay.rest.get(self.action_id) if replay is not None else None
        if rest is not None:
            self.volume_ml = float(rest)
        self.dispenser = self.bench.dispensers[self.reagent]
        self._cut: dict | None = None
        self.start_action(reagent=self.reagent, volume_ml=self.volume_ml, requested_ml=self.requested_ml,
                          **({"rest_of_cut_dose": True} if rest is not None else {}), **self.started_fields())
        aid, recorder = self.action_id, self.ctx.recorder

        self._sent_up_to: float | None = None

        def on_valve(event, **fields):
            if event == "valve_open":
                self._sent_up_to = fields.get("up_to_ml")
            recorder.emit(VALVE_EVENTS[event](action_id=aid, reagent=self.reagent, **fields))

        self.dispenser.on_valve = on_valve
        try:
            self.dispenser.start(self.volume_ml)
        except Exception as exc:
            if self._sent_up_to is not None and not self.dispenser.busy:
                # the opening was sent and not confirmed: it may run to its end (the board ends it)
                self._record_cut(float(self._sent_up_to), estimated=True,
                                 reason=f"the opening was sent and not confirmed: {_describe(exc)}")
            raise

    def requested_volume_ml(self) -> float:
        """The dose asked for: the node's ``volume`` (a ``titrate`` dose computes its own)."""
        return float(self.spec.params["volume"])

    def started_fields(self) -> dict:
        """More fields for the dose's ``action_started`` (a computed dose: the reading it came from)."""
        return {}

    def poll(self) -> Status:
        try:
            done = self.dispenser.poll()
        except Exception:
            if not self.dispenser.busy:  # the dose ended (a watchdog, a stuck valve): what it delivered counts
                self._record_cut(float(self.dispenser.last_volume_ml), estimated=True)
            raise
        if not done:
            return Status.RUNNING
        delivered = float(self.dispenser.last_volume_ml)
        self.ctx.dispensed_ml[self.reagent] = self.ctx.dispensed_ml.get(self.reagent, 0.0) + delivered
        self.dispenser.on_valve = None
        self.finish_action(reagent=self.reagent, volume_ml=delivered, requested_ml=self.volume_ml,
                           total_ml=self.ctx.dispensed_ml[self.reagent],
                           fill_left_ml=float(self.dispenser.fill_ml))
        spill = self.spilled()  # the dose left the reservoir (it counts), but not where it should go
        return Status.SUCCESS if spill is None else self.fail(f"dispense {self.reagent}: {spill}")

    def _record_cut(self, delivered: float, estimated: bool, reason: str = "") -> None:
        if self._cut is not None:
            return
        self.dispenser.on_valve = None
        self.ctx.dispensed_ml[self.reagent] = self.ctx.dispensed_ml.get(self.reagent, 0.0) + delivered
        self._cut = {"reagent": self.reagent, "volume_ml": delivered, "requested_ml": self.volume_ml,
                     "estimated": estimated}
        self.ctx.recorder.emit(ev.DispenseCancelled(action_id=self.action_id, reagent=self.reagent,
                                volume_ml=delivered, requested_ml=self.volume_ml, estimated=estimated,
                                fill_left_ml=float(self.dispenser.fill_ml),
                                reason=reason or ev.ABSENT))

    def cancel(self) -> None:
        if self._cut is not None:
            return
        try:
            delivered = self.dispenser.cancel()
        except Exception as exc:  # the close could not be sent: the model's figure up to now, estimated
            self._record_cut(float(self.dispenser.last_volume_ml), estimated=True,
                             reason=f"the valve could not be confirmed closed: {_describe(exc)}")
            raise
        self._record_cut(float(delivered), estimated=False)

    def cut_fields(self) -> dict:
        return dict(self._cut) if self._cut else {}

    def work_deadline(self) -> float | None:
        return self.dispenser.next_deadline()


class RelayLeaf(BenchLeaf):
    """Switches a relay on or off; SUCCESS once the board confirms the new state."""

    action_kind = "relay"

    def start(self) -> None:
        self.relay = self.bench.relays[self.spec.params["name"]]
        self.on = bool(self.spec.params["state"])
        self.start_action(relay=self.relay.name, on=self.on)
        self.relay.set(self.on)

    def poll(self) -> Status:
        if self.relay.confirmed() != self.on:
            return self.fail(f"relay {self.relay.name} did not switch {'on' if self.on else 'off'}")
        self.finish_action(relay=self.relay.name, on=self.on)
        return Status.SUCCESS


class CaptureLeaf(BenchLeaf):
    """Takes an image and stores it; with ``vial``, measures the liquid's colour at the vial's click point
    (CIELAB) and its delta E against the vial's first image.

    A camera frame can take a while (a RealSense waits for its next frame) and the colour segmentation
    ~0.1 s, so both run on a worker thread started in ``initialise``; ``update`` polls it."""

    _worker: Thread | None = None

    action_kind = "image"

    def start(self) -> None:
        import threading

        self.name = self.spec.params["name"]
        self.vial = self.spec.params.get("vial")
        self.taken_at = self.ctx.now()  # the frame's time, whenever the worker is done with it
        self.start_action(name=self.name, vial=self.vial)
        self._result: dict[str, Any] = {}
        camera, click = self.bench.camera, self.bench.vials.get(self.vial) if self.vial is not None else None
        if camera is None:
            raise RuntimeError(f"capture {self.name}: the lab has no camera")
        if self.vial is not None and click is None:
            raise RuntimeError(f"capture {self.name}: the lab has no click point for vial {self.vial!r}")

        def work():
            try:
                image = camera.capture()
                self._result["image"] = image
                check = getattr(camera, "check_brightness", None)  # a user's own camera may not have it
                if check is not None:
                    self._result["brightness"] = check(image)
                if self.vial is not None:
                    from bt_lab.drivers.colour import vial_colour

                    assert click is not None, "a vial's click point was found before the worker started"
                    self._result["lab"] = tuple(float(x) for x in vial_colour(image, click))
            except Exception as exc:  # handed to update(), which fails the leaf with it
                self._result["error"] = exc

        self._worker = threading.Thread(target=work, name=f"capture {self.name}", daemon=True)
        self._worker.start()

    def poll(self) -> Status:
        assert self._worker is not None, "a capture polled has its worker"
        if self._worker.is_alive():
            return Status.RUNNING
        if "error" in self._result:
            raise self._result["error"]
        from bt_lab.drivers.colour import delta_e

        fields: dict[str, Any] = {"vial": self.vial, "time_s": self.taken_at}
        if "brightness" in self._result:
            fields["brightness"], warning = self._result["brightness"]
            if warning is not None:  # the colours of this image are not comparable with the first one's
                self.ctx.recorder.emit(ev.CameraDrift(action_id=self.action_id, image=self.name,
                                        brightness=fields["brightness"], warning=warning))
        if self.vial is not None:
            lab = self._result["lab"]
            series = self.ctx.colours.setdefault(self.vial, [])
            series.append((self.taken_at, lab))
            fields.update(L=lab[0], a=lab[1], b=lab[2], delta_e=float(delta_e(series[0][1], lab)))
        where = self.ctx.recorder.image(self.name, self._result["image"], action_id=self.action_id, **fields)
        self.finish_action(name=self.name, file=where, **fields)
        return Status.SUCCESS

    def waiting_on_wall(self) -> bool:
        """True while the worker runs: the runner then waits in real time and leaves the clock alone."""
        return bool(self._worker is not None and self._worker.is_alive())

    def work_deadline(self) -> float | None:
        return self.ctx.now()  # the worker's result is wanted at once: no time passes for it


class WaitLeaf(BenchLeaf):
    """Waits for ``duration`` on the run's clock. Only waits: a simulated run jumps the clock to its
    deadline. (``wait: {until: ...}`` is ``control.WaitUntil``, whose condition is a real child.)"""

    def start(self) -> None:
        now = self.ctx.now()
        wait_id = self.action_id
        replay = self.ctx.replay
        if replay is not None and wait_id in replay.waits:
            self.deadline = replay.waits[wait_id]  # a resumed run waits out the original deadline
        else:
            self.deadline = now + float(self.spec.params["duration"])
            self.ctx.recorder.emit(ev.WaitStarted(wait_id=wait_id, deadline=self.deadline))

    def poll(self) -> Status:
        return Status.SUCCESS if self.ctx.now() >= self.deadline else Status.RUNNING

    def work_deadline(self) -> float | None:
        return self.deadline


class _ProbeRead(BenchLeaf):
    """Requests a probe reading in ``initialise`` and waits for it."""

    def probe_name(self) -> str:
        return self.spec.params["probe"]

    def start(self) -> None:
        self.probe = self.bench.probes[self.probe_name()]
        self.requested_at = self.ctx.now()
        self.probe.request()

    def reading(self):
        """The reading, None while it is pending; raises after ``ctx.probe_timeout_s``."""
        reading = self.probe.poll()
        if reading is None and self.ctx.now() - self.requested_at > self.ctx.probe_timeout_s:
            self.probe.cancel()
            raise TimeoutError(f"probe {self.probe_name()} gave no reading within {self.ctx.probe_timeout_s:g} s")
        if reading is not None:
            self.ctx.readings[self.probe_name()] = (reading.time_s, reading.value)
        return reading

    def cancel(self) -> None:
        self.probe.cancel()

    def work_deadline(self) -> float | None:
        t = self.probe.next_deadline()
        return t if t is not None else self.requested_at + self.ctx.probe_timeout_s


class MeasureLeaf(_ProbeRead):
    """Reads a probe once and records the value (a pH reading also makes a titration row)."""

    def already_done(self) -> bool:
        replay = self.ctx.replay
        return bool(replay is not None and self.action_id in replay.measurements)

    def poll(self) -> Status:
        reading = self.reading()
        if reading is None:
            return Status.RUNNING
        probe = self.bench.lab.probes[self.probe_name()]
        self.ctx.recorder.measurement(probe.kind, float(reading.value), probe=self.probe_name(),
                                      unit=reading.unit, time_s=reading.time_s,
                                      dispensed_ml=dict(self.ctx.dispensed_ml), action_id=self.action_id)
        return Status.SUCCESS


# ---------------------------------------------------------------------------------------------------------
# Conditions


class ElapsedCondition(BenchLeaf):
    """SUCCESS when at least ``at_least`` seconds of the run's clock have passed, else FAILURE."""

    def poll(self) -> Status:
        passed = self.ctx.now() - self.ctx.start_time
        return Status.SUCCESS if passed >= float(self.spec.params["at_least"]) else Status.FAILURE


class ThresholdCondition(_ProbeRead):
    """Compares a probe's value with a threshold: SUCCESS when it is at least / below it, else FAILURE
    (``reason`` stays None, so that it can be told apart from a probe error).

    The value is fresh: a reading taken since the last action that changed the world and at most
    ``ctx.reading_fresh_s`` ago (say, by the ``measure`` of a titration round, retried if the probe dropped out) is
    used as it is; otherwise the probe is read now. The reading the condition last failed on is never used
    again: a ``wait`` that checks again after ``ctx.probe_poll_s`` reads the probe, however long
    ``reading_fresh_s`` is."""

    def __init__(self, spec, ctx, loops=()):
        super().__init__(spec, ctx, loops)
        self.at_least = spec.type.endswith("_at_least")
        self.failed_on: float | None = None  # the time of the reading it last failed on
        self.fresh: float | None = None
        self.fresh_time: float | None = None

    def start(self) -> None:
        last = self.ctx.readings.get(self.probe_name())
        self.fresh = self.fresh_time = None
        if last is not None and last[0] >= self.ctx.last_change and last[0] != self.failed_on \
                and self.ctx.now() - last[0] <= self.ctx.reading_fresh_s:
            self.fresh, self.fresh_time = last[1], last[0]
        if self.fresh is None:
            super().start()

    def cancel(self) -> None:
        if self.fresh is None:
            super().cancel()

    def work_deadline(self) -> float | None:
        return None if self.fresh is not None else super().work_deadline()

    def poll(self) -> Status:
        if self.fresh is not None:
            value, taken = float(self.fresh), self.fresh_time
        else:
            reading = self.reading()
            if reading is None:
                return Status.RUNNING
            value, taken = float(reading.value), reading.time_s
            probe = self.bench.lab.probes[self.probe_name()]
            self.ctx.recorder.measurement(probe.kind, value, probe=self.probe_name(), unit=reading.unit,
                                          time_s=reading.time_s, dispensed_ml=dict(self.ctx.dispensed_ml),
                                          source="condition")
        threshold = float(self.spec.params["value"])
        ok = value >= threshold if self.at_least else value < threshold
        self.feedback_message = f"{value:.2f} {'>=' if self.at_least else '<'} {threshold:g}: {ok}"
        self.failed_on = None if ok else taken
        return Status.SUCCESS if ok else Status.FAILURE


class ColourChanged(BenchLeaf):
    """SUCCESS when the vial's latest image differs from its first by at least ``delta_e`` (CIEDE2000);
    FAILURE while it does not, or before there are two images of it."""

    def poll(self) -> Status:
        from bt_lab.drivers.colour import delta_e

        series = self.ctx.colours.get(self.spec.params["vial"], [])
        if len(series) < 2:
            return Status.FAILURE
        d = float(delta_e(series[0][1], series[-1][1]))
        self.feedback_message = f"delta E {d:.1f}"
        return Status.SUCCESS if d >= float(self.spec.params["delta_e"]) else Status.FAILURE
