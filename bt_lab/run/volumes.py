"""Pre-flight chemistry: the protocol's volumes run forward before the first drop.

``check_volumes(protocol, lab)`` walks the expanded tree in the order a run meets it (every child of a selector,
in order: a later one runs after an earlier one failed, perhaps after it dosed) and keeps, after every dispense
and every pour, each vessel's fill and each reservoir's level (a ``titrate`` counts its whole ``total``: its
doses depend on readings). Loops run their largest possible number of rounds: ``repeat: {times}`` and
``retry: {times}`` that many, ``repeat: {until, at_most}`` ``at_most`` rounds. It refuses, located at the node
(path:line:col), a protocol that can

- overflow a vessel (its capacity: ``vessel_capacity_ml``, from the lab's labware model),
- draw a reservoir below empty (the lab file's ``reservoir: {volume}``),
- dispense with nothing under the spout (no held vessel brought under it by ``predispense``, and no
  standing container under the outlet in the lab's geometry),

and it warns where a loop's bound makes the outcome depend on a reading (``repeat until`` with
``at_most``: checked for all its rounds, a run usually stops earlier; without ``at_most``: checked for
one round only).

What is where follows the skills' meaning: ``pick`` holds the movable thing whose place the object is
(``beaker_pick`` -> the beaker), ``predispense`` brings the held vessel under the reagent's spout,
``postdispense`` takes it away, ``pour`` empties it into the object's container, ``place`` sets it down
at the object. The simulated world (``bt_lab.sim.world``) does the same physically; this check only
needs the names and the lab's poses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bt_lab.config.located import Problem
from bt_lab.tree import registry

__all__ = ["VolumeCheck", "check_volumes", "refuse_bad_volumes", "validate_volumes", "vessel_capacity_ml",
           "MAX_STEPS"]

#: leaf visits the check makes at most (nested loops of many rounds): beyond, it warns and stops
MAX_STEPS = 200_000
EPS_ML = 1e-6


def _labware(lab) -> dict:
    return getattr(lab, "labware", None) or {}


def _is_fixed_container(lab, name: str) -> bool:
    item = _labware(lab).get(name)
    if item is not None:
        return item.is_vessel and not item.movable
    return name == "flask" or name.endswith("_flask")


def _changes_volumes(spec) -> bool:
    """Whether a node below ``spec`` (or ``spec``) moves liquid: a pour, or a type that adds a reagent (its
    record's ``doses``)."""
    for n in spec.walk():
        t = registry.node_type(n.type)
        if n.type == "pour" or (t is not None and t.doses is not None):
            return True
    return False


def vessel_capacity_ml(lab, name: str) -> float | None:
    """The capacity (mL) of the container ``name`` (a fixed one such as ``flask`` or a movable thing such
    as ``beaker`` or ``vial_a``); None when it holds no liquid (a lid). The ONE place capacities are read:
    the lab's labware model (``lab.labware``, ``bt_lab.config.labware``), else the vessel kind its name
    implies (``VESSELS``)."""
    item = _labware(lab).get(name)
    if item is not None:
        return float(item.capacity_ml) if item.capacity_ml else None
    from bt_lab.config.labware import VESSELS

    if _is_fixed_container(lab, name):
        kind = "flask"
    elif name in getattr(lab, "vials", {}):
        kind = "vial"
    elif name.startswith("lid"):
        return None
    elif name.startswith("beaker"):
        kind = "beaker"
    else:
        kind = "vial"
    cap = VESSELS[kind].capacity_ml
    return float(cap) if cap > 0 else None


@dataclass
class VolumeCheck:
    problems: list[Problem] = field(default_factory=list)
    warnings: list[Problem] = field(default_factory=list)
    fills: dict[str, float] = field(default_factory=dict)  # vessel -> largest fill reached (mL)
    reservoirs: dict[str, float] = field(default_factory=dict)  # reagent -> lowest level reached (mL)

    @property
    def ok(self) -> bool:
        return not self.problems


class _Budget(Exception):
    pass


class _Walk:
    def __init__(self, lab):
        self.lab = lab
        self.out = VolumeCheck()
        self.held: str | None = None
        self.under: str | None = None  # the reagent whose spout the held vessel is under
        self.contents: dict[str, dict[str, float]] = {}
        self.level = {r: float(d.reservoir.volume_ml) for r, d in lab.dispensers.items()}
        self.out.reservoirs = dict(self.level)
        objects = lab.objects
        labware = _labware(lab)
        if labware:  # the labware model says what is movable and where it stands
            self.movables = sorted((n for n, it in labware.items() if it.movable), key=len, reverse=True)
            self.at = {m: labware[m].at for m in self.movables}
        else:
            self.movables = sorted({n[: -len("_pick")] for n in objects if n.endswith("_pick") and len(n) > 5}
                                   | {v for v in getattr(lab, "vials", {}) if f"{v}_stand" in objects},
                                   key=len, reverse=True)
            self.at = {m: (f"{m}_pick" if f"{m}_pick" in objects else f"{m}_stand") for m in self.movables}
        self.reported: set[tuple[str, str]] = set()
        self.steps = 0
        self.round_note = ""

    # -- helpers ------------------------------------------------------------------------------------------
    def where(self, spec) -> tuple[str, int, int]:
        s = spec.source
        return (s.path, s.line, s.col)

    def problem(self, spec, key: str, message: str) -> None:
        if (spec.path, key) in self.reported:
            return
        self.reported.add((spec.path, key))
        self.out.problems.append(Problem(*self.where(spec), f"{spec.name}: {message}{self.round_note}"))

    def thing_of(self, obj: str | None) -> str | None:
        """The movable thing an object names a place of (``beaker_pick`` -> ``beaker``)."""
        if obj is None:
            return None
        for m in self.movables:
            if obj == m or obj.startswith(m + "_"):
                return m
        return None

    def fill(self, vessel: str) -> float:
        return sum(self.contents.get(vessel, {}).values())

    def add(self, spec, vessel: str, added: dict[str, float]) -> None:
        cap = vessel_capacity_ml(self.lab, vessel)
        box = self.contents.setdefault(vessel, {})
        before = sum(box.values())
        for r, ml in added.items():
            box[r] = box.get(r, 0.0) + ml
        after = sum(box.values())
        self.out.fills[vessel] = max(self.out.fills.get(vessel, 0.0), after)
        if cap is None:
            self.problem(spec, "overflow", f"{vessel} holds no liquid, yet {sum(added.values()):g} mL would go "
                                           "into it")
        elif after > cap + EPS_ML:
            what = ", ".join(f"{ml:g} mL {r}" for r, ml in sorted(box.items()))
            self.problem(spec, "overflow", f"the {vessel} ({cap:g} mL) would overflow: {what} "
                                           f"({after:g} mL) with {before:g} mL in it before")

    def receiver_below(self, reagent: str) -> str | None:
        """A standing container under the reagent's outlet, by the lab's poses (as the world decides)."""
        from bt_lab.sim.world import SPOUT_ABOVE_M, SPOUT_DROP_M, SPOUT_REACH_M

        d = self.lab.dispensers[reagent]
        if d.at not in self.lab.objects:
            return None
        spout = self.lab.objects[d.at].pose[:3, 3]
        best, best_z = None, -math.inf
        labware = _labware(self.lab)
        names = set(self.lab.objects) | set(labware)
        standing = [(n, n) for n in names if _is_fixed_container(self.lab, n)]
        standing += [(m, self.at[m]) for m in self.movables if m != self.held and self.at.get(m)]
        for name, place in standing:
            if vessel_capacity_ml(self.lab, name) is None:
                continue
            item = labware.get(name)
            if place in self.lab.objects:
                mouth = self.lab.objects[place].pose[:3, 3].copy()
            elif item is not None and place == name:
                mouth = item.pose[:3, 3].copy()
            else:
                continue
            if item is not None and item.movable:
                mouth[2] += float(item.mouth_height_m or 0.0)  # a movable vessel's frame is at its base
            drop = float(spout[2] - mouth[2])
            if float(np.hypot(*(spout[:2] - mouth[:2]))) <= SPOUT_REACH_M and -SPOUT_ABOVE_M <= drop <= SPOUT_DROP_M:
                if mouth[2] > best_z:
                    best, best_z = name, float(mouth[2])
        return best

    # -- the walk -----------------------------------------------------------------------------------------
    def visit(self, spec) -> None:
        self.steps += 1
        if self.steps > MAX_STEPS:
            raise _Budget()
        t = registry.node_type(spec.type)
        if spec.kind == "skill":
            self.skill(spec)
        elif t is not None and t.doses is not None:  # a dispense's volume; a titrate's total, the most it adds
            self.dispense(spec, float(spec.params[t.doses]))
        elif t is not None and t.loop:
            self.loop(spec)
        else:  # a selector's later child runs when an earlier one failed, which may have dosed: the worst
            for child in spec.children:  # case is every child, in order (and so for every other node)
                self.visit(child)

    def loop(self, spec) -> None:
        p = spec.params
        times = p.get("times")
        until = p.get("until") or p.get("while")
        if times is None and until is not None:
            at_most = p.get("at_most")
            changes = _changes_volumes(spec)
            if at_most is None:
                rounds = 1
                if changes:
                    self.out.warnings.append(Problem(*self.where(spec), f"{spec.name}: no at_most: the volumes "
                                                     "depend on a reading and were checked for one round only"))
            else:
                rounds = int(at_most)
                if changes:
                    self.out.warnings.append(Problem(*self.where(spec), f"{spec.name}: volumes checked for all "
                                                     f"{rounds} rounds (at_most); how many a run makes depends "
                                                     "on a reading"))
        else:
            rounds = int(times) if times is not None else 1
            if times is None and _changes_volumes(spec):
                self.out.warnings.append(Problem(*self.where(spec), f"{spec.name}: neither times nor until: the "
                                                 "volumes were checked for one round only"))
        body = spec.children
        outer = self.round_note
        for k in range(rounds):
            self.round_note = f"{outer} (in round {k + 1} of {rounds} of '{spec.name}')" if rounds > 1 else outer
            for child in body:
                self.visit(child)
            inside = {c.path for c in spec.walk()}
            if any(path in inside for path, _ in self.reported):
                break  # once a round went wrong, the later ones only repeat it
        self.round_note = outer

    def skill(self, spec) -> None:
        t, p = spec.type, spec.params
        obj = p.get("object")
        if t == "pick":
            thing = self.thing_of(obj)
            if thing is not None:
                self.held, self.under = thing, None
        elif t == "place":
            if self.held is not None:
                self.at[self.held] = obj
            self.held, self.under = None, None
        elif t == "predispense":
            reagent = p.get("reagent") or next((r for r, d in self.lab.dispensers.items() if d.at == obj), None)
            self.under = reagent if self.held is not None else None
        elif t == "postdispense":
            self.under = None
        elif t == "pour" and self.held is not None:
            contents = self.contents.pop(self.held, {})
            if sum(contents.values()) <= EPS_ML:
                return
            target = obj if _is_fixed_container(self.lab, obj) else self.thing_of(obj)
            if target is None or vessel_capacity_ml(self.lab, target) is None:
                self.problem(spec, "spill", f"pours {sum(contents.values()):g} mL with no container at {obj}")
                return
            self.add(spec, target, contents)

    def dispense(self, spec, volume: float) -> None:
        reagent = spec.params["reagent"]
        if reagent not in self.level:
            return
        left = self.level[reagent]
        if volume > left + EPS_ML:
            self.problem(spec, "empty", f"draws {volume:g} mL of {reagent} with {max(left, 0.0):g} mL left in its "
                                        f"reservoir ({self.lab.dispensers[reagent].reservoir.volume_ml:g} mL "
                                        "at the start): refill it, or dispense less")
        self.level[reagent] = left - volume
        self.out.reservoirs[reagent] = min(self.out.reservoirs[reagent], self.level[reagent])
        receiver: str | None
        if self.held is not None and self.under == reagent:
            receiver = self.held
        else:
            receiver = self.receiver_below(reagent)
        if receiver is None:
            holding = f"the {self.held} is held but not under it (no predispense)" if self.held else \
                "nothing is held under it"
            self.problem(spec, "spout", f"{volume:g} mL of {reagent} with nothing under the spout: {holding}")
            return
        self.add(spec, receiver, {reagent: volume})


def check_volumes(protocol, lab) -> VolumeCheck:
    """Run the protocol's volumes forward on ``lab`` (see the module's doc). Never raises on a tree the
    loader accepted."""
    walk = _Walk(lab)
    try:
        walk.visit(protocol.root)
    except _Budget:
        root = protocol.root
        walk.out.warnings.append(Problem(root.source.path, root.source.line, root.source.col,
                                         f"the volumes were checked for the first {MAX_STEPS} steps only "
                                         "(loops of very many rounds)"))
    return walk.out


def refuse_bad_volumes(protocol, lab) -> VolumeCheck:
    """The pre-flight hook: ``check_volumes``, raising ``ConfigError`` (exit 2, every problem located)
    when the protocol can overflow a vessel, empty a reservoir or dispense onto the bench."""
    from bt_lab.config.located import ConfigError

    check = check_volumes(protocol, lab)
    if check.problems:
        raise ConfigError(check.problems)
    return check


def validate_volumes(files, lab_path, err) -> list[Problem]:
    """``bt-lab validate FILE... --lab LAB``, its chemistry part (called once the files load): the volume
    check of every protocol file against the lab; returns the problems, prints the warnings on ``err``.
    Without a lab there is nothing to check against: no problems."""
    from bt_lab.config.lab import load_lab
    from bt_lab.config.located import ConfigError, Problems, load_yaml
    from bt_lab.tree.loader import file_kind, load_protocol

    if not lab_path:
        return []
    problems: list[Problem] = []
    try:
        lab = load_lab(lab_path)
        for path in files:
            root = load_yaml(path, Problems())
            if root is None or file_kind(root) == "lab":
                continue
            check = check_volumes(load_protocol(path, lab=lab), lab)
            for w in check.warnings:
                print(f"warning: {w}", file=err)
            problems += check.problems
    except ConfigError as exc:  # (the loader passed these files: not expected)
        problems += list(exc.problems)
    return problems
