"""The registry of protocol node types: every node's kind and parameters, known before anything runs.

The loader checks files against it (like BehaviorTree.CPP's port lists), the JSON Schema and the
node reference in ``docs/protocols.md`` are generated from it, and the py_trees builder maps each
``NodeType.name`` to a behaviour class.

Kinds:
  composite  children in order (``sequence``, ``selector``, ``parallel``)
  decorator  one child under ``do`` (``retry``, ``timeout``, ``repeat``, ``invert``, ``guard``)
  action     a device action (``dispense``, ``relay``, ``capture``, ``wait``, ``measure``, ``titrate``)
  condition  a check that is SUCCESS or FAILURE (``elapsed``, ``ph_at_least``...)
  skill      a learned manipulation skill from the skill library (``pick``, ``pour``...)

Parameter types (``Param.type``) and what the loader hands on in ``NodeSpec.params``:
  object, reagent, relay, probe, camera, vial   a name in the lab file (str)
  skill                                         a skill name in the skill library (str)
  volume / duration / temperature               a quantity string; handed on as float mL / s / degC
  ph                                            a bare number in [0, 14] (float)
  number / int / bool / string / name           plain values (``name``: a file-safe name)
  switch                                        on/off or true/false (bool)
  choice                                        one of ``Param.choices`` (str)
  condition                                     a condition node (a ``NodeSpec``)
  child / children                              the child node(s); handed on as ``NodeSpec.children``
Every node also takes ``label`` (a text shown in displays and journals).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from . import factories

KINDS = ("composite", "decorator", "action", "condition", "skill")

NAME_TYPES = ("object", "reagent", "relay", "probe", "camera", "vial")
QUANTITY_TYPES = {"volume": "mL", "duration": "s", "temperature": "degC"}

#: Sane bounds that validate checks (a value past them is a typo, or a run that never ends)
MAX_ROUNDS = 100_000          # times / at_most of a loop
MAX_DURATION_S = 30 * 86400   # a wait, timeout, pause or elapsed time: 30 days
MAX_VOLUME_ML = 10_000.0      # one dose: 10 L
TEMPERATURE_RANGE_C = (-273.15, 1000.0)
PARAM_TYPES = NAME_TYPES + ("skill",) + tuple(QUANTITY_TYPES) + (
    "ph", "number", "int", "bool", "string", "name", "switch", "choice", "condition", "child",
    "children")

LABEL = "label"


@dataclass(frozen=True)
class Param:
    """One parameter of a node type.

    ``unit`` is the unit the loaded value is in (quantities only). ``positive`` / ``minimum``
    bound numbers and quantities. ``probe_kind`` restricts a probe parameter to 'ph' or
    'temperature' probes (``maximum`` bounds from above: counts, durations, volumes have sane
    limits, ``MAX_ROUNDS``, ``MAX_DURATION_S``, ``MAX_VOLUME_ML``); ``default_from`` says how a missing value is
    filled when a lab is known ('lab-camera', 'lab-probe', 'node-type', 'reagent-spout': the spout object of the
    dispenser named by the node's ``reagent``).
    """

    name: str
    type: str
    required: bool = False
    default: Any = None
    doc: str = ""
    choices: tuple[str, ...] = ()
    positive: bool = False
    minimum: float | None = None
    probe_kind: str | None = None
    default_from: str | None = None
    maximum: float | None = None
    #: a condition the node succeeds only once it holds (a wait's or a repeat's ``until``): the node's
    #: success says the condition held (the report shows it so, a condition writing no record of its own)
    held_on_success: bool = False

    @property
    def unit(self) -> str | None:
        return QUANTITY_TYPES.get(self.type)


@dataclass(frozen=True)
class NodeType:
    """A node type. ``shorthand`` names the parameter a bare value fills (``wait: 30 s``);
    ``one_of`` lists groups of parameters of which exactly one must be given; ``aliases`` are
    other spellings of the type; ``example`` is YAML that loads against devices/sim_lab.yaml."""

    name: str
    kind: str
    doc: str
    params: tuple[Param, ...] = ()
    example: str = ""
    shorthand: str | None = None
    one_of: tuple[tuple[str, ...], ...] = ()
    aliases: tuple[str, ...] = ()
    only_with: tuple[tuple[str, str], ...] = field(default=())  # (param, requires param)
    #: ``build(spec, ctx, loops, build_child) -> behaviour`` (see ``bt_lab.tree.factories``)
    build: Build | None = None
    #: the display name of a node without a label: a template over its parameters (``"measure {probe}"``:
    #: quantities written with their unit, conditions by their name, switches as on/off, a missing value
    #: as ``?``), or a callable ``describe(params) -> str``; None: the type's name
    describe: Describe | None = None
    #: a fallback: its children are alternatives, and a successful run normally meets only the first
    fallback: bool = False
    #: the library skills shipped for a skill node type (its default skill first)
    library_skills: tuple[str, ...] = ()
    #: (smaller, larger): pairs of parameters the loader refuses in the wrong order (a smallest dose
    #: above the largest)
    ordered: tuple[tuple[str, str], ...] = ()
    #: an action that adds its ``reagent``: the volume parameter that bounds what one node adds in all
    #: (``volume`` of a dispense, ``total`` of a titrate); pre-flight's volume walk counts it
    doses: str | None = None
    #: a loop: its children run again, ``times`` rounds, or up to ``at_most`` rounds ``until``/``while``
    #: a condition holds; pre-flight counts the volumes of every round
    loop: bool = False

    def display_name(self, params: Mapping[str, Any]) -> str:
        """The name a node of this type is shown with when it has no label."""
        if self.describe is None:
            return self.name
        if callable(self.describe):
            return self.describe(params)
        return self.describe.format_map(_Shown(self, params))

    def param(self, name: str) -> Param | None:
        for p in self.params:
            if p.name == name:
                return p
        return None

    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.params) + (LABEL,)


Build = Callable[..., Any]
Describe = str | Callable[[Mapping[str, Any]], str]


class _Shown(dict):
    """A node's parameters as a display template reads them."""

    def __init__(self, t: NodeType, params: Mapping[str, Any]):
        super().__init__()
        self.t, self.params = t, params

    def __missing__(self, key: str) -> str:
        return shown(self.params.get(key), self.t.param(key))


def shown(value: Any, p: Param | None) -> str:
    """One parameter value as a display name writes it."""
    if value is None:
        return "?"
    if hasattr(value, "path") and hasattr(value, "name"):  # a condition (a NodeSpec)
        return str(value.name)
    if p is not None and p.type in QUANTITY_TYPES:
        from bt_lab.config.units import format_quantity

        return format_quantity(value, p.type) if isinstance(value, float) else "?"
    if p is not None and p.type == "switch":
        return "on" if value else "off"
    if p is not None and p.type == "ph":
        return f"{value:g}" if isinstance(value, float) else "?"
    return str(value)


def children_on_success_path(spec) -> tuple:
    """The children of ``spec`` that a successful run reaches: a fallback's first child (its later
    children are alternatives for when it fails), every child of anything else. Pre-flight's order
    of motions and the report's reading of a tree both walk a tree with this."""
    t = node_type(spec.type)
    children = tuple(spec.children)
    return children[:1] if t is not None and t.fallback else children


def library_skill_names() -> tuple[str, ...]:
    """Every skill the shipped library has for the skill node types, in registration order."""
    return tuple(s for t in REGISTRY.values() if t.kind == "skill" for s in (t.library_skills or (t.name,)))


REGISTRY: dict[str, NodeType] = {}
ALIASES: dict[str, str] = {}


def register(node_type: NodeType) -> NodeType:
    """Add a node type (and its aliases); a clash with a known type is an error. A type without a
    ``build`` cannot run, so it is refused."""
    if node_type.build is None or not callable(node_type.build):
        raise ValueError(f"node type {node_type.name!r} has no build factory")
    if node_type.kind not in KINDS:
        raise ValueError(f"unknown kind {node_type.kind!r}")
    for p in node_type.params:
        if p.type not in PARAM_TYPES:
            raise ValueError(f"{node_type.name}.{p.name}: unknown parameter type {p.type!r}")
    _check_doses(node_type)
    _check_loop(node_type)
    if isinstance(node_type.describe, str):
        _check_template(node_type)
    elif node_type.describe is not None and not callable(node_type.describe):
        raise ValueError(f"node type {node_type.name!r}: describe is a template (a str) or a function of the "
                         f"parameters, not {type(node_type.describe).__name__}")
    for name in (node_type.name,) + node_type.aliases:
        if name in REGISTRY or name in ALIASES:
            raise ValueError(f"node type {name!r} is already registered")
    REGISTRY[node_type.name] = node_type
    for alias in node_type.aliases:
        ALIASES[alias] = node_type.name
    return node_type


def _given(p: Param) -> bool:
    """Whether every node of the type has a value for ``p``: it is required, or has a default."""
    return p.required or p.default is not None


def _check_doses(t: NodeType) -> None:
    """``doses`` is what pre-flight's volume walk counts: an action whose every node names a lab's reagent
    and a volume (a value it could not read would stop the walk, or leave the dose uncounted)."""
    if t.doses is None:
        return
    dose, reagent = t.param(t.doses), t.param("reagent")
    why = None
    if dose is None or dose.type != "volume":
        why = "names no volume parameter"
    elif reagent is None:
        why = "has no 'reagent' parameter"
    elif t.kind != "action":
        why = f"is on {'an' if t.kind[0] in 'aeiou' else 'a'} {t.kind}: only an action doses (its children " \
              "would go unchecked)"
    elif not _given(dose) or isinstance(dose.default, str):
        why = f"'{dose.name}' is optional: make it required (or give it a default in mL)"
    elif reagent.type != "reagent":
        why = f"'reagent' is a {reagent.type}, not a reagent of the lab (Param type 'reagent')"
    elif not _given(reagent):
        why = "'reagent' is optional: make it required"
    if why is not None:
        raise ValueError(f"node type {t.name!r}: doses={t.doses!r} {why}")


def _check_loop(t: NodeType) -> None:
    """``loop`` is how pre-flight counts rounds: ``times`` (a whole number), or ``until``/``while`` (a
    condition) with ``at_most`` (a whole number); a loop is a decorator or a composite (it has children)."""
    if not t.loop:
        return
    why = None
    if t.kind not in ("decorator", "composite"):
        why = f"is on {'an' if t.kind[0] in 'aeiou' else 'a'} {t.kind}: a loop runs its children again"
    else:
        for name in ("times", "at_most"):
            p = t.param(name)
            if p is not None and p.type != "int":
                why = f"'{name}' is a {p.type}: pre-flight counts its rounds, a whole number (Param type 'int')"
                break
        else:
            conds = [p for p in t.params if p.name in ("until", "while")]
            if any(p.type != "condition" for p in conds):
                why = "'until'/'while' is not a condition"
            elif t.param("times") is None and not conds:
                why = ("has neither 'times' nor 'until'/'while': pre-flight could not tell how many rounds it "
                       "runs")
    if why is not None:
        raise ValueError(f"node type {t.name!r}: loop=True {why}")


def _check_template(t: NodeType) -> None:
    """A describe template names only the type's parameters (a typo would show every node as ``?``)."""
    import string

    template = str(t.describe)
    names = [p.name for p in t.params]
    try:
        fields = [f for _, f, _, _ in string.Formatter().parse(template) if f is not None]
    except ValueError as exc:
        raise ValueError(f"describe {template!r} is not a format template ({exc})") from None
    for f in fields:
        root = f.split(".", 1)[0].split("[", 1)[0]
        if not root or root.isdigit():
            raise ValueError(f"describe {template!r} has a field without a parameter's name ('{{{f}}}')")
        if root not in names:
            raise ValueError(f"describe {template!r} names {root!r}, which is not a parameter of {t.name} "
                             f"(its parameters: {', '.join(names) or 'none'})")


def node_type(name: str) -> NodeType | None:
    """The node type called ``name`` (or one of its aliases), else None."""
    return REGISTRY.get(ALIASES.get(name, name))


def type_names(with_aliases: bool = True) -> list[str]:
    """Every registered type name (and alias), sorted."""
    names = set(REGISTRY)
    if with_aliases:
        names |= set(ALIASES)
    return sorted(names)


def of_kind(kind: str) -> list[NodeType]:
    return [t for t in REGISTRY.values() if t.kind == kind]


# --------------------------------------------------------------------------------------------
# Composites

_MEMORY = Param("memory", "bool", default=True,
                doc="true: a child that ended is not ticked again (the usual case); false: every "
                    "tick starts again from the first child (reactive)")
_CHILDREN = Param("children", "children", required=True, doc="the child nodes, in order")

register(NodeType(
    "sequence", "composite",
    "Runs its children in order. SUCCESS when all succeed; FAILURE as soon as one fails.",
    (_CHILDREN, _MEMORY), shorthand="children", build=factories.sequence, describe="sequence",
    example="sequence:\n  - pick: {object: beaker_pick}\n  - pour: {object: flask}\n"
            "  - place: {object: beaker_pick}\n"))

register(NodeType(
    "selector", "composite",
    "Fallback: tries its children in order until one succeeds. SUCCESS at the first child that "
    "succeeds; FAILURE when all fail.",
    (_CHILDREN, _MEMORY), shorthand="children", aliases=("fallback",), fallback=True,
    build=factories.selector, describe="selector",
    example="selector:\n  - ph_at_least: 12\n  - dispense: {reagent: NaOH, volume: 4 mL}\n"))

register(NodeType(
    "parallel", "composite",
    "Ticks all children together. policy all: SUCCESS when every child succeeded; policy one: "
    "SUCCESS as soon as one child succeeds (the others are stopped). FAILURE when any child "
    "fails.",
    (_CHILDREN, Param("policy", "choice", default="all", choices=("all", "one"),
                      doc="all: every child must succeed; one: the first success ends it")),
    shorthand="children", build=factories.parallel, describe="parallel ({policy})",
    example="parallel:\n  policy: all\n  children:\n    - relay: {name: heater, state: on}\n"
            "    - relay: {name: stir_plate, state: on}\n"))

# --------------------------------------------------------------------------------------------
# Decorators

_DO = Param("do", "child", required=True, doc="the child node")

register(NodeType(
    "retry", "decorator",
    "Runs the child up to `times` times until it succeeds, `pause` apart. SUCCESS when an attempt "
    "succeeds; FAILURE when all attempts failed.",
    (Param("times", "int", required=True, minimum=1, maximum=MAX_ROUNDS, doc="attempts in all (at least 1)"),
     Param("pause", "duration", minimum=0, default=0.0, maximum=MAX_DURATION_S,
           doc="how long to wait after a failed attempt before the next (default: none)"), _DO),
    build=factories.retry, describe="retry x{times}", loop=True,
    example="retry:\n  times: 5\n  pause: 30 s\n  do:\n    measure: {probe: ph}\n"))

register(NodeType(
    "timeout", "decorator",
    "Runs the child; if it is still running after `duration`, stops it and fails. Reads the "
    "run's clock, so a simulated run jumps ahead.",
    (Param("duration", "duration", required=True, positive=True, maximum=MAX_DURATION_S,
           doc="how long the child may run"), _DO),
    build=factories.timeout, describe="timeout {duration}",
    example="timeout:\n  duration: 2 h\n  do:\n    wait:\n      until: {temperature_at_least: 45 degC}\n"))

register(NodeType(
    "repeat", "decorator",
    "Runs the child again and again: `times` times, or until the condition `until` holds (checked "
    "before each round, so nothing runs if it already holds). FAILURE when the child fails or "
    "when `at_most` rounds ran without the condition holding.",
    (Param("times", "int", minimum=1, maximum=MAX_ROUNDS, doc="number of rounds"),
     Param("until", "condition", held_on_success=True, doc="stop (SUCCESS) when this condition holds"),
     Param("at_most", "int", minimum=1, maximum=MAX_ROUNDS, doc="with until: a safety limit on rounds"),
     _DO),
    one_of=(("times", "until"),), only_with=(("at_most", "until"),), build=factories.repeat, loop=True,
    describe=lambda p: f"repeat until {shown(p['until'], None)}" if p.get("until") is not None
    else f"repeat x{p.get('times')}",
    example="repeat:\n  until: {ph_at_least: 12}\n  at_most: 60\n  do:\n"
            "    dispense: {reagent: NaOH, volume: 4 mL}\n"))

register(NodeType(
    "invert", "decorator",
    "Runs the child and swaps SUCCESS and FAILURE.",
    (_DO,), build=factories.invert, describe="invert",
    example="invert:\n  do:\n    ph_below: 12\n"))

register(NodeType(
    "guard", "decorator",
    "Runs the child while watching a condition on every tick; if the condition fails, the child "
    "is stopped and the guard fails.",
    (Param("while", "condition", required=True, doc="must hold while the child runs"), _DO),
    build=factories.guard,
    describe=lambda p: f"guard while {shown(p['while'], None)}" if p.get("while") is not None else "guard",
    example="guard:\n  while: {temperature_below: 80 degC}\n  do:\n    wait: 10 min\n"))

# --------------------------------------------------------------------------------------------
# Device actions

register(NodeType(
    "dispense", "action",
    "Opens a dispenser's valve long enough to deliver `volume` of `reagent` (from the reservoir's "
    "calibrated, fill-dependent flow).",
    (Param("reagent", "reagent", required=True, doc="a dispenser of the lab, by reagent"),
     Param("volume", "volume", required=True, positive=True, maximum=MAX_VOLUME_ML,
           doc="volume to deliver (mL)")),
    build=factories.leaf("DispenseLeaf"), describe="dispense {volume} {reagent}", doses="volume",
    example="dispense: {reagent: KAuCl4, volume: 4 mL}\n"))

register(NodeType(
    "relay", "action",
    "Switches a relay of the lab (heater, stir plate) on or off.",
    (Param("name", "relay", required=True, doc="a relay of the lab"),
     Param("state", "switch", required=True, doc="on or off")),
    build=factories.leaf("RelayLeaf"), describe="{name} {state}",
    example="relay: {name: heater, state: on}\n"))

register(NodeType(
    "capture", "action",
    "Takes an image with the camera and stores it under `name` (with the run's loop counters). "
    "With `vial`, the vial's colour is measured at its click point and recorded.",
    (Param("camera", "camera", default_from="lab-camera",
           doc="a camera of the lab; default: the lab's camera"),
     Param("name", "name", required=True, doc="a file-safe name for the image"),
     Param("vial", "vial", doc="the vial in view, for colour measurement")),
    build=factories.leaf("CaptureLeaf"), describe="capture {name}",
    example="capture: {camera: wrist, name: vial_a, vial: vial_a}\n"))

register(NodeType(
    "wait", "action",
    "Waits for `duration`, or until the condition `until` holds. RUNNING while waiting; a "
    "simulated run jumps the clock.",
    (Param("duration", "duration", minimum=0, maximum=MAX_DURATION_S, doc="how long to wait"),
     Param("until", "condition", held_on_success=True, doc="wait until this condition holds")),
    shorthand="duration", one_of=(("duration", "until"),), build=factories.wait,
    describe=lambda p: f"wait until {shown(p['until'], None)}" if p.get("until") is not None
    and hasattr(p["until"], "path") else f"wait {shown(p.get('duration'), Param('duration', 'duration'))}",
    example="wait: 30 s\n"))

register(NodeType(
    "measure", "action",
    "Reads a probe once and records the value. FAILURE when the probe gives no valid reading.",
    (Param("probe", "probe", required=True, doc="a probe of the lab"),),
    shorthand="probe", build=factories.leaf("MeasureLeaf"), describe="measure {probe}",
    example="measure: {probe: ph}\n"))

register(NodeType(
    "titrate", "action",
    "Doses `reagent` until the pH probe reads `target` +- `tolerance`, each dose computed from the "
    "readings: the first dose is `largest_dose`; then a damped secant (Newton) step on the measured "
    "curve, `damping` x (target - pH) x dV/dpH from the last two readings, at most twice the previous "
    "dose, clamped to [`smallest_dose`, `largest_dose`] and to what is left of `total`, so doses get "
    "smaller near the target. Each round reads the pH (a fresh reading is reused), then doses, then "
    "waits `settle` before the next reading. SUCCESS within the tolerance; FAILURE past the target by "
    "more than the tolerance (overshoot), or when `total` is used up. Each dose is an ordinary "
    "journaled dispense; pre-flight counts the whole `total` against the reservoir and the vessel.",
    (Param("reagent", "reagent", required=True, doc="the dispenser of the titrant, by reagent"),
     Param("probe", "probe", probe_kind="ph", default_from="lab-probe",
           doc="a pH probe of the lab; default: the lab's only pH probe"),
     Param("target", "ph", required=True, doc="the pH to stop at (a bare number, 0 to 14)"),
     Param("tolerance", "number", default=0.2, positive=True, maximum=7.0,
           doc="SUCCESS within target +- tolerance, in pH (default 0.2)"),
     Param("largest_dose", "volume", required=True, positive=True, maximum=MAX_VOLUME_ML,
           doc="the largest dose (mL), also the first"),
     Param("smallest_dose", "volume", required=True, positive=True, maximum=MAX_VOLUME_ML,
           doc="the smallest dose (mL), at most largest_dose"),
     Param("total", "volume", required=True, positive=True, maximum=MAX_VOLUME_ML,
           doc="the most it may add in all (mL); pre-flight checks this much against the reservoir and "
               "the vessel"),
     Param("settle", "duration", default=30.0, minimum=0, maximum=MAX_DURATION_S,
           doc="mixing time after each dose, before the next reading (default 30 s)"),
     Param("attempts", "int", default=1, minimum=1, maximum=100,
           doc="attempts at each reading, `settle` apart (a probe's dropout; default 1)"),
     Param("damping", "number", default=0.15, positive=True, maximum=1.0,
           doc="the fraction of the secant step taken (default 0.15)")),
    build=factories.titrate, describe="titrate {reagent} to pH {target}", doses="total",
    ordered=(("smallest_dose", "largest_dose"), ("largest_dose", "total")),
    example="titrate: {reagent: NaOH, probe: ph, target: 10, largest_dose: 10 mL, smallest_dose: 0.1 mL,\n"
            "          total: 300 mL, settle: 30 s}\n"))

# --------------------------------------------------------------------------------------------
# Conditions

register(NodeType(
    "elapsed", "condition",
    "SUCCESS when at least `at_least` has passed since the run started, else FAILURE.",
    (Param("at_least", "duration", required=True, minimum=0, maximum=MAX_DURATION_S,
           doc="time since the run started"),),
    shorthand="at_least", build=factories.leaf("ElapsedCondition"), describe="elapsed >= {at_least}",
    example="elapsed: {at_least: 1 h}\n"))

for _name, _kind, _type, _cmp, _ex in (
        ("temperature_at_least", "temperature", "temperature", "at least", "45 degC"),
        ("temperature_below", "temperature", "temperature", "below", "80 degC"),
        ("ph_at_least", "ph", "ph", "at least", "12"),
        ("ph_below", "ph", "ph", "below", "7")):
    _what = "temperature" if _kind == "temperature" else "pH"
    register(NodeType(
        _name, "condition",
        f"Reads a {_what} probe: SUCCESS when the {_what} is {_cmp} `value`, else FAILURE.",
        (Param("value", _type, required=True,
               minimum=TEMPERATURE_RANGE_C[0] if _type == "temperature" else None,
               maximum=TEMPERATURE_RANGE_C[1] if _type == "temperature" else None,
               doc=f"the threshold {_what}"
               + (" (degC)" if _type == "temperature" else " (a bare number, 0 to 14)")),
         Param("probe", "probe", probe_kind=_kind, default_from="lab-probe",
               doc=f"a {_what} probe of the lab; default: the lab's only {_what} probe")),
        shorthand="value", build=factories.leaf("ThresholdCondition"),
        describe=f"{_what} {'>=' if _cmp == 'at least' else '<'} {{value}}",
        example=f"{_name}: {{probe: {'thermometer' if _kind == 'temperature' else 'ph'}, "
                f"value: {_ex}}}\n"))

register(NodeType(
    "colour_changed", "condition",
    "Compares the vial's latest image with its first: SUCCESS when the colour difference (CIE "
    "delta E) is at least `delta_e`, else FAILURE.",
    (Param("vial", "vial", required=True, doc="a vial of the lab"),
     Param("delta_e", "number", required=True, positive=True,
           doc="threshold colour difference (CIE delta E, no unit)")),
    aliases=("color_changed",), build=factories.leaf("ColourChanged"),
    describe="colour of {vial} changed (dE >= {delta_e})",
    example="colour_changed: {vial: vial_b, delta_e: 10}\n"))

# --------------------------------------------------------------------------------------------
# Skills

def _describe_skill(name: str):
    def describe(p: Mapping[str, Any]) -> str:
        target = p.get("object") or p.get("reagent") or "?"
        skill = p.get("skill")
        return f"{name} {target}" + (f" [{skill}]" if skill and skill != name else "")
    return describe


def _skill_param(kind: str) -> Param:
    return Param("skill", "skill", default_from="node-type",
                 doc=f"the library skill to use; default: {kind}")


_AT_SPOUT = {"predispense": "Moves the held vessel under a dispenser's spout.",
             "postdispense": "Moves the held vessel away from a dispenser's spout."}
#: The skill node types, in the order the library's generator makes their skills: (doc, example object,
#: the library's skills for the type). These records are the one list of skill names.
_SKILLS = {
    "pick": ("Picks the object up (grasp at the object's pose).", "vial_a_pick", ()),
    "place": ("Places the held object at the object's pose.", "vial_a_stand", ()),
    "pour": ("Pours the held container into the object.", "flask", ()),
    "predispense": (_AT_SPOUT["predispense"], None, ()),
    "postdispense": (_AT_SPOUT["postdispense"], None, ()),
    "stirrer": ("Turns the stir plate's knob.", "stir_plate", ("stirrer", "stirrer_magnetite")),
    "view": ("Brings the object (a vial on its stand) before the wrist camera.", "vial_a_stand", ()),
}

for _name, (_doc, _obj, _library) in _SKILLS.items():
    if _name in _AT_SPOUT:
        register(NodeType(
            _name, "skill",
            _doc + " Give the reagent (its dispenser's `at` object is used) or the object itself.",
            (Param("reagent", "reagent", doc="a dispenser of the lab, by reagent"),
             Param("object", "object", default_from="reagent-spout",
                   doc="the spout's object; filled from the reagent's dispenser when a lab is known"),
             _skill_param(_name)),
            one_of=(("reagent", "object"),), build=factories.leaf("SkillLeaf"),
            describe=_describe_skill(_name), library_skills=_library or (_name,),
            example=f"{_name}: {{reagent: KAuCl4}}\n"))
        continue
    register(NodeType(
        _name, "skill",
        _doc + " SUCCESS when the planned motion ended; FAILURE when planning or motion failed.",
        (Param("object", "object", required=True, doc="the task-relevant object of the lab"),
         _skill_param(_name)),
        shorthand="object", build=factories.leaf("SkillLeaf"), describe=_describe_skill(_name),
        library_skills=_library or (_name,),
        example=(f"{_name}: {{object: {_obj}}}\n" if _name != "stirrer"
                 else "stirrer: {object: stir_plate, skill: stirrer_magnetite}\n")))

del _name, _kind, _type, _cmp, _ex, _what, _doc, _obj, _library

#: the node types bt-lab ships (registered above); any other is a user's (``bt_lab.tree.plugins``)
BUILT_IN: frozenset[str] = frozenset(REGISTRY)
