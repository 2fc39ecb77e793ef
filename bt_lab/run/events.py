"""The journal's schema: one frozen dataclass per event a run writes, one writer, one parser.

A journal line is a JSON object with ``time`` (the run's clock, s), ``event`` (the event's name) and the
event's own fields. Here each event is a type:

- ``ActionStarted(action_id=..., kind=..., ...)`` and the others below carry their fields as attributes.
  A field that was not given is ``ABSENT`` (falsy, and left out of the line), which is not the same as
  ``None`` (written as ``null``): a journal's line keeps exactly the keys it was written with.
- ``to_json(event)`` (or ``event.to_json()``) gives the line's dict; ``parse(line_or_dict)`` gives the
  event back. ``parse`` keeps keys it does not know in ``event.extra`` (an older or newer writer's), and
  raises ``EventError`` on a line of the wrong shape: no ``event`` name, no finite ``time`` where one is
  given, a required field missing. A name it does not know parses to ``UnknownEvent``.
- ``build(name, **fields)`` is how the old ``Recorder.event(name, **fields)`` call makes its event during
  the move to typed events: an unknown name or field raises ``EventError``.
- ``at_resolution(event)`` rounds an event's numbers to what the instruments resolve (the table in
  ``docs/runs.md``): the journal writes every event through it, so no line carries float noise.

This module imports only the standard library: it is the one module of ``bt_lab.run`` that lower layers
(``tree``) may import.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

__all__ = ["ABSENT", "Event", "EventError", "UnknownEvent", "EVENTS", "build", "parse", "to_json",
           "at_resolution", "RESOLUTION", "fields_of", "with_own"]


class _Absent:
    """The value of a field an event was written without (not ``None``: that is written as ``null``)."""

    _it: _Absent | None = None

    def __new__(cls):
        if cls._it is None:
            cls._it = super().__new__(cls)
        return cls._it

    def __repr__(self) -> str:
        return "ABSENT"

    def __bool__(self) -> bool:
        return False

    def __reduce__(self):
        return (_Absent, ())


#: a field not given (left out of the journal line)
ABSENT: Any = _Absent()


class EventError(ValueError):
    """A journal line of the wrong shape, or an event built with a name or a field the schema lacks."""


# -- resolution ----------------------------------------------------------------------------------------------
#: digits after the point at which each kind of number is written (docs/runs.md, "Numbers")
RESOLUTION = {
    "time": 3,       # s: the clock's 1 ms
    "volume": 4,     # mL: below one ms of a valve (0.5 mL/s gives 0.0005 mL per ms)
    "total": 2,      # mL: the titration's x axis, as a chemist reads a burette
    "ph": 2,         # pH: a pH probe's resolution
    "temperature": 2,  # degC
    "derivative": 3,  # pH/mL
    "colour": 2,     # CIELAB L*, a*, b* and delta E (CIEDE2000)
    "length": 6,     # m: a micrometre, far below the arm's repeatability (0.1 mm)
}


def _opt(res: str | None = None) -> Any:
    """An optional field (``ABSENT`` unless given); ``res`` names its number's resolution."""
    return field(default=ABSENT, metadata={"res": res} if res else {})


def _req(res: str | None = None) -> Any:
    """A required field; ``res`` names its number's resolution."""
    return field(metadata={"res": res} if res else {})


def _round(value: Any, digits: int) -> Any:
    if isinstance(value, bool) or value is None or value is ABSENT:
        return value
    if isinstance(value, float):
        return round(value, digits) if math.isfinite(value) else value
    if isinstance(value, dict):
        return {k: _round(v, digits) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(_round(v, digits) for v in value)
    item = getattr(value, "item", None)  # a numpy scalar
    if callable(item) and not isinstance(value, (int, str)):
        try:
            return _round(item(), digits)
        except (TypeError, ValueError):
            return value
    return value


def _plain(value: Any) -> Any:
    """A value as JSON can hold it: numpy scalars and arrays as Python numbers and lists, a non-finite
    float as its text (``"nan"``), tuples as lists."""
    if isinstance(value, float):
        return value if math.isfinite(value) else str(value)
    if isinstance(value, (str, int, bool)) or value is None:
        return value
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    tolist = getattr(value, "tolist", None)  # numpy scalars and arrays
    if callable(tolist):
        return _plain(tolist())
    return str(value)


# -- the events ----------------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True, repr=False)
class Event:
    """A journal event. ``EVENT`` is its name in the journal; ``DURABLE`` events are fsync'd as they are
    written (what resume relies on); an ``OPEN`` event takes fields the schema does not list (a device's
    own record of itself). ``time`` is set by the journal when it writes the event; ``extra`` holds keys
    a parsed line had that the schema does not know."""

    EVENT: ClassVar[str] = ""
    DURABLE: ClassVar[bool] = False
    OPEN: ClassVar[bool] = False

    time: float | None = field(default=None, metadata={"res": "time"})
    extra: Mapping[str, Any] = field(default_factory=dict, repr=False)

    @property
    def event(self) -> str:
        return self.EVENT

    def get(self, key: str, default: Any = None) -> Any:
        """A field by name (or an extra key), ``default`` when absent: dict-like reading for callers that
        are not yet typed."""
        if key == "event":
            return self.EVENT
        names = _field_names(type(self))
        if key in names:
            value = getattr(self, key)
            return default if value is ABSENT or (key == "time" and value is None) else value
        return self.extra.get(key, default)

    def __contains__(self, key: object) -> bool:
        """``key in event``: the field is given (not absent), or the parsed line had that extra key."""
        return isinstance(key, str) and self.get(key, ABSENT) is not ABSENT

    def to_json(self) -> dict:
        return to_json(self)

    def __repr__(self) -> str:
        given = {k: v for k, v in to_json(self).items() if k != "event"}
        return f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in given.items())})"


def _field_names(cls) -> tuple[str, ...]:
    names = _FIELDS.get(cls)
    if names is None:
        names = _FIELDS[cls] = tuple(f.name for f in dataclasses.fields(cls)
                                     if f.name != "extra" and not f.metadata.get("internal"))
    return names


_FIELDS: dict[type, tuple[str, ...]] = {}

#: the JSON values each annotation of a field takes (a number is any int or float but a bool)
_JSON_TYPES: dict[str, tuple[type, ...]] = {"str": (str,), "float": (int, float), "int": (int,), "bool": (bool,),
                                            "list": (list,), "dict": (dict,), "None": (type(None),)}
_TYPES: dict[type, dict[str, tuple[tuple[type, ...], str]]] = {}


def _field_types(cls) -> dict[str, tuple[tuple[type, ...], str]]:
    """Each field's accepted JSON types and their words, from its annotation (``float | None``); a field
    annotated ``Any`` (or anything else) is not checked."""
    found = _TYPES.get(cls)
    if found is None:
        found = {}
        for f in dataclasses.fields(cls):
            if f.name in ("time", "extra"):
                continue
            words = [w.strip() for w in str(f.type).split("|")]
            if all(w in _JSON_TYPES for w in words):
                found[f.name] = (tuple(t for w in words for t in _JSON_TYPES[w]), " or ".join(words))
        _TYPES[cls] = found
    return found


def _wrong_type(cls, given: Mapping[str, Any]) -> str:
    """The first field of ``given`` whose JSON value its annotation does not take, as a problem; ''."""
    for name, (types, words) in _field_types(cls).items():
        if name not in given:
            continue
        value = given[name]
        if isinstance(value, bool) and bool not in types:  # JSON's true is no number
            return f"'{name}' must be {words}, not {json.dumps(value)}"
        if not isinstance(value, types):
            return f"'{name}' must be {words}, not {json.dumps(value, default=str)[:40]}"
    return ""


@dataclass(frozen=True, kw_only=True, repr=False)
class UnknownEvent(Event):
    """A line whose ``event`` this schema does not know (a newer writer's): kept, never matched. Its
    name is ``event_name``; all its other keys are in ``extra``."""

    event_name: str = field(default="", metadata={"internal": True})

    @property
    def event(self) -> str:
        return self.event_name


# the run
@dataclass(frozen=True, kw_only=True, repr=False)
class RunStarted(Event):
    EVENT = "run_started"
    protocol: str = _opt()
    lab: str | None = _opt()
    backend: str = _opt()
    clock: str = _opt()
    speed: float | None = _opt()
    realtime: bool = _opt()
    seed: int = _opt()
    skills: str | None = _opt()
    fingerprint: dict = _opt()


@dataclass(frozen=True, kw_only=True, repr=False)
class Tree(Event):
    """The expanded protocol tree (``run.report.tree_snapshot``): a node a line, depth first."""

    EVENT = "tree"
    nodes: list = _req()


@dataclass(frozen=True, kw_only=True, repr=False)
class Preflight(Event):
    EVENT = "preflight"
    path: str = _opt()
    leaf: str = _opt()
    skill: str = _opt()
    object: str = _opt()
    ok: bool = _opt()
    rmrc_steps: int = _opt()
    deviation_m: float = _opt("length")
    failure: str | None = _opt()
    message: str = _opt()
    clearance_m: float = _opt("length")
    clearance_bodies: list = _opt()
    collision: dict = _opt()
    grasp_problem: str = _opt()


@dataclass(frozen=True, kw_only=True, repr=False)
class PreflightVolumes(Event):
    EVENT = "preflight_volumes"
    fills_ml: dict = _opt("volume")
    reservoirs_low_ml: dict = _opt("volume")
    warnings: list = _opt()


@dataclass(frozen=True, kw_only=True, repr=False)
class RunResumed(Event):
    EVENT = "run_resumed"
    from_time: float = _opt("time")
    accepted_changes: Any = _opt()
    fingerprint: dict = _opt()


@dataclass(frozen=True, kw_only=True, repr=False)
class Restored(Event):
    """A resumed run put something back as the journal left it: the simulated ``world``, a ``relay``."""

    EVENT = "restored"
    world: str = _opt()
    relay: str = _opt()
    on: bool = _opt()


@dataclass(frozen=True, kw_only=True, repr=False)
class MovedToStart(Event):
    EVENT = "moved_to_start"
    q_from: list | None = _opt()
    q_to: list = _opt()


@dataclass(frozen=True, kw_only=True, repr=False)
class FaultInjected(Event):
    EVENT = "fault_injected"
    fault: str = _opt()
    at: float = _opt("time")


@dataclass(frozen=True, kw_only=True, repr=False)
class FaultUnavailable(Event):
    EVENT = "fault_unavailable"
    fault: str = _opt()
    reason: str = _opt()


@dataclass(frozen=True, kw_only=True, repr=False)
class Paused(Event):
    EVENT = "paused"
    reason: str = _opt()


@dataclass(frozen=True, kw_only=True, repr=False)
class Unpaused(Event):
    EVENT = "unpaused"


@dataclass(frozen=True, kw_only=True, repr=False)
class Error(Event):
    EVENT = "error"
    reason: str = _opt()


@dataclass(frozen=True, kw_only=True, repr=False)
class RunFinished(Event):
    EVENT = "run_finished"
    status: str = _opt()
    reason: str = _opt()


@dataclass(frozen=True, kw_only=True, repr=False)
class SafeState(Event):
    EVENT = "safe_state"
    DURABLE = True
    made_safe: Any = _opt()


# actions
@dataclass(frozen=True, kw_only=True, repr=False)
class _ActionFields(Event):
    """The fields of a world-changing action (``kind``: motion, dispense, relay, image), as started."""

    action_id: str = _req()
    kind: str = _req()
    path: str = _opt()
    # dispense
    reagent: str = _opt()
    volume_ml: float = _opt("volume")
    requested_ml: float | None = _opt("volume")
    rest_of_cut_dose: bool = _opt()
    # a titrate's computed dose (action_started): the reading it came from
    computed: bool = _opt()
    ph: float = _opt("ph")
    target_ph: float = _opt("ph")
    titration_used_ml: float = _opt("volume")
    # motion
    skill: str = _opt()
    object: str = _opt()
    rows: int = _opt()
    rmrc_steps: int = _opt()
    deviation_m: float = _opt()
    deviation_chord: float = _opt()
    # relay
    relay: str = _opt()
    on: bool = _opt()
    # image
    name: str = _opt()
    vial: str | None = _opt()


@dataclass(frozen=True, kw_only=True, repr=False)
class _Finish(_ActionFields):
    ok: bool = _opt()
    reason: str = _opt()
    # dispense
    total_ml: float = _opt("volume")
    fill_left_ml: float = _opt("volume")
    estimated: bool = _opt()
    unconfirmed_ml: float = _opt("volume")
    # motion
    q_end: list = _opt()
    # image
    file: str | None = _opt()
    time_s: float = _opt("time")
    brightness: float = _opt()
    L: float = _opt("colour")
    a: float = _opt("colour")
    b: float = _opt("colour")
    delta_e: float = _opt("colour")
    marked_done: bool = _opt()


@dataclass(frozen=True, kw_only=True, repr=False)
class ActionStarted(_ActionFields):
    EVENT = "action_started"
    DURABLE = True


@dataclass(frozen=True, kw_only=True, repr=False)
class ActionFinished(_Finish):
    """An action's end: ``ok`` (absent only in hand-written journals), ``reason`` when it failed; a dose's
    ``volume_ml`` is what it delivered (``tree.ledger``)."""

    EVENT = "action_finished"
    DURABLE = True


@dataclass(frozen=True, kw_only=True, repr=False)
class InterruptedMarkedDone(_Finish):
    """``resume --interrupted done``: the operator says the interrupted action is over. A dose's
    ``delivered_ml`` is what it delivered: its ``dispense_cancelled`` counts that already, except
    ``assumed_ml``, an opening that was sent and never confirmed when the run died, which the operator's
    ``done`` says ran (``tree.ledger`` counts it here)."""

    EVENT = "interrupted_marked_done"
    delivered_ml: float = _opt("volume")
    assumed_ml: float = _opt("volume")


@dataclass(frozen=True, kw_only=True, repr=False)
class InterruptedRest(Event):
    EVENT = "interrupted_rest"
    action_id: str = _req()
    kind: str = _opt()
    reagent: str = _opt()
    delivered_ml: float = _opt("volume")
    rest_ml: float | None = _opt("volume")


@dataclass(frozen=True, kw_only=True, repr=False)
class InterruptedRedo(Event):
    EVENT = "interrupted_redo"
    action_id: str = _req()
    kind: str = _opt()


@dataclass(frozen=True, kw_only=True, repr=False)
class DispenseCancelled(Event):
    """A dose cut short: ``volume_ml`` delivered, ``estimated`` when the valve was not confirmed closed,
    ``unconfirmed_ml`` an opening sent and never confirmed (``tree.ledger``)."""

    EVENT = "dispense_cancelled"
    DURABLE = True
    action_id: str = _req()
    reagent: str = _opt()
    volume_ml: float = _opt("volume")
    requested_ml: float | None = _opt("volume")
    estimated: bool = _opt()
    fill_left_ml: float = _opt("volume")
    unconfirmed_ml: float = _opt("volume")
    reason: str = _opt()


@dataclass(frozen=True, kw_only=True, repr=False)
class _Valve(Event):
    DURABLE = True
    action_id: str = _req()
    reagent: str = _opt()
    channel: int = _opt()


@dataclass(frozen=True, kw_only=True, repr=False)
class ValveOpen(_Valve):
    """An opening of ``ms``, journaled before it is sent: the dose's fill at its start, the model's
    cumulative volume before it and if it runs to its end."""

    EVENT = "valve_open"
    ms: int = _opt()
    dose_fill_ml: float = _opt("volume")
    open_before_ms: int = _opt()
    before_ml: float = _opt("volume")
    up_to_ml: float = _opt("volume")


@dataclass(frozen=True, kw_only=True, repr=False)
class ValveOpened(_Valve):
    """The board confirmed the opening: it is certain (the board ends it itself)."""

    EVENT = "valve_opened"
    ms: int = _opt()


@dataclass(frozen=True, kw_only=True, repr=False)
class ValveClosed(_Valve):
    EVENT = "valve_closed"
    by: str = _opt()
    delivered_ml: float = _opt("volume")


@dataclass(frozen=True, kw_only=True, repr=False)
class Measurement(Event):
    """A probe reading. ``value`` is written at the probe kind's resolution (pH 0.01, degC 0.01). A pH
    reading of a ``measure`` is a titration row too: ``total_dispensed_ml`` of ``titrant``,
    ``pH_first_derivative`` (``""`` on the first row), ``temperature_C`` (``""`` without a thermometer).
    ``source: condition`` marks a condition's check. ``dispensed_ml`` only in memory (``Recorder``)."""

    EVENT = "measurement"
    kind: str = _req()
    value: float = _req()
    probe: str = _opt()
    unit: str = _opt()
    time_s: float = _opt("time")
    action_id: str = _opt()
    source: str = _opt()
    dispensed_ml: dict = _opt("volume")
    total_dispensed_ml: float = _opt("total")
    pH_first_derivative: float | str = _opt("derivative")
    titrant: str | None = _opt()
    temperature_C: float | str = _opt("temperature")
    titrant_ml: float = _opt("volume")  # a titrate's reading: the titrant's total when read


@dataclass(frozen=True, kw_only=True, repr=False)
class MotionPath(Event):
    """A motion's joint path as sent to the arm: ``file`` (``data/motions/NNNN.csv``), its ``rows``, and
    the gripper ``events`` as ``[row, action]``."""

    EVENT = "motion_path"
    action_id: str = _opt()
    file: str = _opt()
    rows: int = _opt()
    events: list = _opt()
    skill: str = _opt()
    object: str = _opt()


@dataclass(frozen=True, kw_only=True, repr=False)
class Image(Event):
    """An image kept by the in-memory ``Recorder`` (the journal's record of an image is its action's
    ``action_finished``)."""

    EVENT = "image"
    name: str = _opt()
    action_id: str = _opt()
    vial: str | None = _opt()
    time_s: float = _opt("time")
    brightness: float = _opt()
    L: float = _opt("colour")
    a: float = _opt("colour")
    b: float = _opt("colour")
    delta_e: float = _opt("colour")


@dataclass(frozen=True, kw_only=True, repr=False)
class CameraDrift(Event):
    EVENT = "camera_drift"
    action_id: str = _opt()
    image: str = _opt()
    brightness: float = _opt()
    warning: str = _opt()


@dataclass(frozen=True, kw_only=True, repr=False)
class CameraSettings(Event):
    """What the camera was opened with (``drivers.camera``'s ``settings``); a camera may add its own."""

    EVENT = "camera_settings"
    OPEN = True
    name: str = _opt()
    driver: str = _opt()
    device: Any = _opt()
    serial: Any = _opt()
    width: int = _opt()
    height: int = _opt()
    fps: float = _opt()
    warmup_frames: int = _opt()
    brightness_drift: float = _opt()
    noise_sd: float = _opt()
    exposure: dict = _opt()
    white_balance: dict = _opt()


@dataclass(frozen=True, kw_only=True, repr=False)
class ProbeDevice(Event):
    EVENT = "probe_device"
    probe: str = _opt()
    device: str = _opt()


# the tree
@dataclass(frozen=True, kw_only=True, repr=False)
class NodeFinished(Event):
    EVENT = "node_finished"
    node_id: str = _req()
    path: str = _opt()
    node: str = _opt()
    name: str = _opt()
    status: str = _req()
    reason: str = _opt()


@dataclass(frozen=True, kw_only=True, repr=False)
class WaitStarted(Event):
    EVENT = "wait_started"
    wait_id: str = _req()
    deadline: float = _req("time")


@dataclass(frozen=True, kw_only=True, repr=False)
class Check(Event):
    EVENT = "check"
    check_id: str = _req()
    status: str = _req()
    detail: str = _opt()


@dataclass(frozen=True, kw_only=True, repr=False)
class TitrationFinished(Event):
    """A ``titrate`` node ended: ``status``, ``reason`` (within, overshoot, the total used), the last ``ph``,
    the mL it ``used``, its ``rounds``."""

    EVENT = "titration_finished"
    path: str = _opt()
    status: str = _req()
    reason: str = _opt()
    ph: float = _opt("ph")
    used_ml: float = _opt("volume")
    rounds: int = _opt()


@dataclass(frozen=True, kw_only=True, repr=False)
class Spill(Event):
    """Liquid the simulated world saw land where it should not (an overflow, nothing under a spout)."""

    EVENT = "spill"
    action_id: str = _opt()
    path: str = _opt()
    source: str = _opt()
    reason: str = _opt()
    contents_ml: dict = _opt("volume")
    volume_ml: float = _opt("volume")
    at_s: float = _opt("time")


@dataclass(frozen=True, kw_only=True, repr=False)
class LeafFailed(Event):
    EVENT = "leaf_failed"
    path: str = _opt()
    node: str = _opt()
    reason: str = _opt()


@dataclass(frozen=True, kw_only=True, repr=False)
class CancelFailed(Event):
    EVENT = "cancel_failed"
    path: str = _opt()
    reason: str = _opt()


def _concrete(cls: type[Event]) -> list[type[Event]]:
    out: list[type[Event]] = []
    for sub in cls.__subclasses__():
        if sub.__dict__.get("EVENT"):
            out.append(sub)
        out.extend(_concrete(sub))
    return out


#: every event type by its journal name
EVENTS: dict[str, type[Event]] = {c.EVENT: c for c in _concrete(Event)}

AnyEvent = Event | Mapping[str, Any] | str | bytes


# -- writer and parser ---------------------------------------------------------------------------------------
def to_json(event: Event) -> dict:
    """The journal line of ``event`` as a dict: ``time`` (when set), ``event``, its given fields in the
    schema's order, then its extra keys. JSON-plain values (numpy as Python, non-finite floats as text)."""
    out: dict[str, Any] = {}
    if event.time is not None:
        out["time"] = _plain(event.time)
    out["event"] = event.event
    for name in _field_names(type(event)):
        if name == "time":
            continue
        value = getattr(event, name)
        if value is not ABSENT:
            out[name] = _plain(value)
    for key, value in event.extra.items():
        out[key] = _plain(value)
    return out


def dumps(event: Event) -> str:
    """One journal line (no newline)."""
    return json.dumps(to_json(event), default=str)


def _finite_time(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def parse(line: AnyEvent) -> Event:
    """The event of a journal line (a JSON text or its dict; an ``Event`` is returned as it is).

    Keys the schema does not know go to ``extra``; a name it does not know gives ``UnknownEvent``.
    Raises ``EventError`` on a line of the wrong shape: not an object, no string ``event``, a ``time``
    that is not a finite number, a required field missing, a field whose value its annotation does not
    take (a number for ``path: str``, a text for ``value: float``; ``Any`` fields take anything)."""
    if isinstance(line, Event):
        return line
    if isinstance(line, (str, bytes)):
        try:
            line = json.loads(line)
        except json.JSONDecodeError as exc:
            raise EventError(f"not JSON: {exc}") from None
    if not isinstance(line, Mapping):
        raise EventError(f"a journal line is a JSON object, not {type(line).__name__}")
    name = line.get("event")
    if not isinstance(name, str):
        raise EventError("a journal line needs a string 'event'")
    time = line.get("time")
    if time is not None and not _finite_time(time):
        raise EventError(f"{name}: 'time' must be a finite number, not {time!r}")
    cls = EVENTS.get(name)
    if cls is None:
        extra = {k: v for k, v in line.items() if k not in ("time", "event")}
        return UnknownEvent(time=time, event_name=name, extra=extra)
    names = _field_names(cls)
    given = {k: v for k, v in line.items() if k in names and k != "time"}
    extra = {k: v for k, v in line.items() if k not in names and k != "event"}
    wrong = _wrong_type(cls, given)
    if wrong:
        raise EventError(f"{name}: {wrong}")
    try:
        return cls(time=time, extra=extra, **given)
    except TypeError as exc:
        raise EventError(f"{name}: {_missing(cls, given) or exc}") from None


def _missing(cls, given) -> str:
    need = [f.name for f in dataclasses.fields(cls)
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
            and f.name not in given]
    return f"missing {', '.join(need)}" if need else ""


def build(name: str, /, **fields: Any) -> Event:
    """The event ``name`` with ``fields`` (the old ``Recorder.event(name, **fields)``). Raises
    ``EventError`` on a name the schema lacks, a field its type lacks (unless the type is ``OPEN``),
    or a required field missing."""
    cls = EVENTS.get(name)
    if cls is None:
        raise EventError(f"no journal event {name!r}; the events are: {', '.join(sorted(EVENTS))}")
    names = _field_names(cls)
    unknown = [k for k in fields if k not in names or k == "time"]
    extra: dict[str, Any] = {}
    if unknown:
        if not cls.OPEN:
            raise EventError(f"{name} has no field {', '.join(map(repr, unknown))}; its fields are: "
                             f"{', '.join(n for n in names if n != 'time')}")
        extra = {k: fields.pop(k) for k in unknown}
    try:
        return cls(extra=extra, **fields)
    except TypeError as exc:
        raise EventError(f"{name}: {_missing(cls, fields) or exc}") from None


def fields_of(name: str) -> tuple[str, ...]:
    """The schema's fields of the event ``name`` (``time`` included); () for a name it does not know."""
    cls = EVENTS.get(name)
    return _field_names(cls) if cls is not None else ()


def with_own(event: Event, own: Mapping[str, Any] | None) -> Event:
    """``event`` carrying ``own``, fields the schema does not list (a user node type's record of its
    action), on its line after the schema's. ``time`` and ``event`` are the line's own: refused."""
    if not own:
        return event
    taken = [k for k in own if k in ("time", "event") or k in _field_names(type(event))]
    if taken:
        raise EventError(f"{event.event}: {', '.join(map(repr, taken))} cannot be a field of your own")
    return dataclasses.replace(event, extra={**event.extra, **own})


def _res_fields(cls: type[Event]) -> tuple[tuple[str, int], ...]:
    found = _RES.get(cls)
    if found is None:
        found = _RES[cls] = tuple((f.name, RESOLUTION[f.metadata["res"]]) for f in dataclasses.fields(cls)
                                  if f.metadata.get("res"))
    return found


_RES: dict[type, tuple[tuple[str, int], ...]] = {}


def at_resolution(event: Event, time: float | None = None) -> Event:
    """``event`` with its numbers rounded to what the instruments resolve (``RESOLUTION``); a
    measurement's ``value`` by its probe kind (pH, temperature). ``time`` stamps an event that has none."""
    changes: dict[str, Any] = {}
    if time is not None and event.time is None:
        changes["time"] = time
    for name, digits in _res_fields(type(event)):
        value = changes.get(name, getattr(event, name))
        if value is ABSENT or value is None or isinstance(value, (bool, str)):
            continue
        rounded = _round(value, digits)
        if rounded != value or type(rounded) is not type(value):
            changes[name] = rounded
        elif name in changes:
            changes[name] = rounded
    if isinstance(event, Measurement) and event.kind in ("ph", "temperature"):
        rounded = _round(event.value, RESOLUTION[event.kind])
        if rounded != event.value or type(rounded) is not type(event.value):
            changes["value"] = rounded
    if not changes:
        return event
    out = copy.copy(event)  # a frozen dataclass: its fields are set once, here, on the copy
    for name, value in changes.items():
        object.__setattr__(out, name, value)
    return out
