"""The simulated world's persistence: it outlives a killed process as a physical one does.

``snapshot(world)`` is everything physical as JSON (contents, poses, what is held, knob, spills, relays,
open valves, the chemistry models' integration state, the reservoirs' true fills, the arm's joints and
gripper width), ``restore(world, state)`` puts it back, and ``persist_to(world, path)`` writes the snapshot
atomically after every change (a ``WorldFile``), so that ``bt-lab resume`` can
``restore_from_file(world, path)``. See ``restore`` for what happens to the time the process was dead.

The world knows nothing of files: it calls its ``on_change(force)`` hook after each change (``force``:
an action ended), and a ``WorldFile`` is that hook. This module reads and sets the world's own state
(it is the world's other half); nothing else does.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bt_lab.config.located import ConfigError, Problem
from bt_lab.sim.chemistry import GoldMix, GoldReduction, HeatingMantle, TitrationFlask, TitrationModel
from bt_lab.sim.world import HEATER_RELAY, KNOB, ROOM_TEMPERATURE_C, Spill

if TYPE_CHECKING:
    from bt_lab.sim.world import SimWorld

__all__ = ["PERSIST_MIN_INTERVAL_S", "SNAPSHOT_FORMAT", "SNAPSHOT_VERSION", "WorldFile", "persist_to", "restore",
           "restore_from_file", "snapshot"]

log = logging.getLogger(__name__)

#: ``format`` and ``version`` of ``snapshot()``.
SNAPSHOT_FORMAT, SNAPSHOT_VERSION = "bt-lab simulated world", 1
#: Wall seconds between two writes of the persisted state for changes that do not end an action
#: (the arm's rows while it moves); an action's end is always written at once.
PERSIST_MIN_INTERVAL_S = 0.2


def snapshot(world: SimWorld) -> dict:
    """Everything physical, as a JSON-serialisable dict (clock time ``time_s``): each thing's pose
    (4x4 lists), place, contents and chemistry (titration, heating mantle, gold reduction), spills,
    relays, the knob, what is held (and how: tool_T_thing), open valves and where their streams go,
    the reservoirs' true fills and the arm's joints and gripper width. ``log`` rides along. Not saved:
    a pH dropout fault (a BLE link problem; a resumed run has a fresh link)."""
    with world.lock:
        things = {}
        for name, t in world.things.items():
            things[name] = {
                "pose": _matrix(t.pose), "at": t.at,
                "contents": None if t.contents is None else {r: float(ml) for r, ml in t.contents.items()},
                "titration": None if t.titration is None else {
                    "model": dataclasses.asdict(t.titration.model),
                    "naoh_added_ml": float(t.titration.naoh_added_ml)},
                "mantle": None if t.mantle is None else _mantle_state(t.mantle),
                "gold": None if t.gold is None else _gold_state(t.gold),
                "gold_started_s": t.gold_started_s,
            }
        reservoirs = {}
        for reagent, r in world.reservoirs.items():
            opening = world._open_valves.get(reagent)
            at = opening["opened_at_s"] if r.is_open and opening else world.clock.now()
            reservoirs[reagent] = {"volume_ml": float(r.volume_at(at)), "open": bool(r.is_open),
                                   "delivered_ml": float(r.delivered_ml),
                                   "open_seconds": float(r.open_seconds)}
        return {
            "format": SNAPSHOT_FORMAT, "version": SNAPSHOT_VERSION,
            "time_s": float(world.clock.now()),
            "lab": str(world.lab.path),
            "things": things,
            "spills": [dict(dataclasses.asdict(s), position=list(s.position)) for s in world.spills],
            "relays_on": {n: bool(on) for n, on in world.relays_on.items()},
            "knob_angle_rad": float(world.knob_angle_rad),
            "held": world.held,
            "held_offset": None if world._offset is None else _matrix(world._offset),
            "knob_tool_angle_rad": world._knob_tool_angle,
            "knob_turn_rad": float(world._knob_turn),
            "pouring": bool(world._pouring),
            "receivers": dict(world._receivers),
            "open_valves": {r: dict(v) for r, v in world._open_valves.items()},
            "tool_pose": None if world._tool is None else _matrix(world._tool),
            "arm": None if world.arm_q is None else {"q": list(world.arm_q),
                                                     "gripper_width_m": world.arm_gripper_width_m},
            "reservoirs": reservoirs,
            "log": [dict(e) for e in world.log],
        }


def restore(world: SimWorld, state: dict) -> None:
    """Make ``world`` what ``snapshot()`` saved, then catch up with the hardware of now.

    Time-dependent models (the mantle, gold reactions) keep the clock times they were saved at and
    integrate on from there to whatever the clock says when next read, with the relays and the
    stirring as saved: the time the process was dead is not simulated (a simulated clock does not run
    then, and a resumed one starts at the journal's last time). Then:

    - a valve that was open is closed at the end of the opening the firmware was given (the firmware
      times openings itself; its watchdog, which would close it after ``watchdog_s`` of host silence,
      is not simulated), and what flowed goes where the stream went when it opened;
    - relays take the board's state now (the emulator's; a fresh board is all off, as the firmware
      watchdog leaves a real one): a changed relay switches at the clock's now, so a heater switched
      on again by the resumed run heats on without a gap;
    - the arm (``world.arm.set_state``) stands still at the saved joints with the saved gripper width.

    Raises ``ValueError`` when ``state`` is not a snapshot of a world with these things (a snapshot
    found malformed halfway leaves the world half restored: build a new one). A half-restored world is
    never written: the world's ``on_change`` hook hears of the restore once, when it is whole.
    """
    _check_header(state)
    saved = set(state.get("things", {}))
    if saved != set(world.things):
        raise ValueError("the saved world's things differ from the lab's: saved only "
                         f"{sorted(saved - set(world.things))}, lab only {sorted(set(world.things) - saved)}")
    unknown = set(state.get("reservoirs", {})) - set(world.reservoirs)
    if unknown:
        raise ValueError(f"the saved world has reservoirs the bench has not: {sorted(unknown)}")
    held = state.get("held")
    if held is not None and held != KNOB and held not in world.things:
        raise ValueError(f"the saved world holds {held!r}, which the lab has not")
    try:
        with world.lock:
            hook, world.on_change = world.on_change, None
            try:
                _restore(world, state)
            finally:
                world.on_change = hook
            if hook is not None:
                hook(True)
    except (KeyError, TypeError) as exc:
        raise ValueError(f"saved simulated world is incomplete or malformed: {type(exc).__name__}: {exc}") from None


def _restore(world: SimWorld, state: dict) -> None:
    saved_at = float(state["time_s"])
    for name, s in state["things"].items():
        t = world.things[name]
        t.pose = np.array(s["pose"], dtype=float).reshape(4, 4)
        t.at = s["at"]
        t.contents = None if s["contents"] is None else {r: float(ml) for r, ml in s["contents"].items()}
        t.titration = None if s["titration"] is None else TitrationFlask(
            TitrationModel(**s["titration"]["model"]), float(s["titration"]["naoh_added_ml"]))
        t.mantle = None if s["mantle"] is None else _mantle_from_state(world.clock, s["mantle"])
        t.gold = None if s["gold"] is None else _gold_from_state(world.clock, s["gold"])
        t.gold_started_s = s["gold_started_s"]
    world.spills = [Spill(float(p["time_s"]), dict(p["contents"]), p["source"], tuple(p["position"]),
                          p["reason"]) for p in state["spills"]]
    world.relays_on.update({n: bool(on) for n, on in state["relays_on"].items()})
    world.knob_angle_rad = float(state["knob_angle_rad"])
    world.held = state["held"]
    world._offset = None if state["held_offset"] is None else np.array(state["held_offset"], dtype=float)
    world._knob_tool_angle = state["knob_tool_angle_rad"]
    world._knob_turn = float(state["knob_turn_rad"])
    world._pouring = bool(state["pouring"])
    world._receivers = dict(state["receivers"])
    world._open_valves = {}
    world._tool = None if state["tool_pose"] is None else np.array(state["tool_pose"], dtype=float)
    world.log = list(state.get("log", []))
    arm = state["arm"]
    if arm is not None:
        world.arm_q = [float(v) for v in arm["q"]]
        world.arm_gripper_width_m = arm["gripper_width_m"]
        if world.arm is not None:
            try:
                world.arm.set_state(np.array(world.arm_q), world.arm_gripper_width_m)
            except Exception as exc:  # the robot's own error (joint limits), said as the world's
                raise ValueError(f"cannot put the arm at the saved joints: {exc}") from None
            if world.tool_pose_now is not None:
                world._tool = np.array(world.tool_pose_now(), dtype=float)
    for reagent, r in state["reservoirs"].items():
        reservoir = world.reservoirs[reagent]
        if reservoir.is_open:
            reservoir.valve_changed(False, world.clock.now())
            reservoir.take_delivered()
        reservoir.refill(float(r["volume_ml"]))
        reservoir.delivered_ml = float(r["delivered_ml"])
        reservoir.open_seconds = float(r["open_seconds"])
        reservoir.take_delivered()  # what was delivered before the save has reached its vessel
    world.note("restored", saved_at_s=saved_at)
    # The hardware of now: valves the firmware closed by itself, relays as the board has them.
    for reagent, r in state["reservoirs"].items():
        if not r["open"]:
            continue
        opening = state["open_valves"].get(reagent) or {"opened_at_s": saved_at, "closes_at_s": None}
        opened = float(opening["opened_at_s"])
        closes = opening["closes_at_s"]
        closes = max(float(closes) if closes is not None else saved_at, opened)
        reservoir = world.reservoirs[reagent]
        reservoir.valve_changed(True, opened)
        reservoir.valve_changed(False, closes)
        world.note("valve_closed_while_away", closes, reagent=reagent)
        world.delivered(reagent, reservoir.take_delivered(), closes)
    now = world.clock.now()
    for name, on in world.board_relays().items():
        if on != world.relays_on.get(name, False):
            world.relay_changed(name, on, now)
    heater = world.relays_on.get(HEATER_RELAY, False)
    for thing in world.things.values():  # the mantle follows the relay as it is now
        if thing.mantle is not None and thing.mantle.relay_on != heater:
            thing.mantle.set_relay(heater, at_s=now)
    world.update_stirring(now)


class WorldFile:
    """``snapshot(world)`` in ``path`` (JSON) after every change: at once when an action ends (a valve
    opens or closes, a relay switches, the gripper acts, a pour, the knob, a motion ends or stops), at most
    every ``min_interval_s`` wall seconds while the arm moves. Each write goes to a temporary file in the
    same folder, then ``os.replace``: the file is always a whole snapshot, whenever the process dies (no
    fsync: it survives the process, not a power cut). ``writes`` counts the writes."""

    def __init__(self, world: SimWorld, path, min_interval_s: float = PERSIST_MIN_INTERVAL_S):
        self.world = world
        self.path = Path(path)
        self.min_interval_s = float(min_interval_s)
        self.writes = 0
        self._wall = -math.inf  # time.monotonic() of the last write
        self._dirty = False

    def changed(self, force: bool) -> None:
        """The world's ``on_change`` hook."""
        # Throttled on wall time on purpose: it limits disk writes, it does not simulate anything.
        if force or time.monotonic() - self._wall >= self.min_interval_s:
            self.write()
        else:
            self._dirty = True

    def flush(self) -> None:
        """Write the state now if a change is not written yet."""
        with self.world.lock:
            if self._dirty:
                self.write()

    def write(self) -> None:
        path = self.path
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        try:
            text = json.dumps(snapshot(self.world), default=_jsonable, allow_nan=False)
            with open(tmp, "w", encoding="utf-8") as fh:
                fh.write(text)
            os.replace(tmp, path)
        except (OSError, ValueError) as exc:  # the run goes on; the last whole snapshot stays in place
            log.warning("could not save the simulated world to %s: %s", path, exc)
            return
        finally:
            self._wall = time.monotonic()
        self._dirty = False
        self.writes += 1


def persist_to(world: SimWorld, path) -> WorldFile | None:
    """From now on keep ``world`` in ``path`` (a ``WorldFile``, installed as the world's ``on_change``);
    writes the current state at once. ``persist_to(world, None)`` stops (returns None)."""
    with world.lock:
        if path is None:
            world.on_change = None
            return None
        file = WorldFile(world, path)
        world.on_change = file.changed
        file.write()
        return file


def _check_header(state: Any) -> None:
    if not isinstance(state, dict) or state.get("format") != SNAPSHOT_FORMAT:
        given = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise ValueError(f"not a saved simulated world (format {given!r})")
    if state.get("version") != SNAPSHOT_VERSION:
        raise ValueError(f"saved simulated world has version {state.get('version')!r}; this bt-lab reads "
                         f"version {SNAPSHOT_VERSION}")


def check_file(path) -> None:
    """What ``restore_from_file`` would refuse before it needs a world: the file unreadable, not JSON, or
    not a saved world of this bt-lab's version. A resume asks this before it writes anything, so such a
    file is bad input (exit 2, the journal as it was), not a failed run. Raises ``ConfigError``."""
    path = Path(path)
    try:
        _check_header(_read(path))
    except ValueError as exc:
        raise ConfigError([Problem(str(path), 1, 1, str(exc))]) from None


def _read(path: Path) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError([Problem(str(path), 1, 1,
                                   f"cannot read the saved simulated world: {exc.strerror or exc}")]) from None
    except UnicodeDecodeError as exc:
        raise ConfigError([Problem(str(path), 1, 1, f"not a saved simulated world (not UTF-8 text: {exc.reason} "
                                   f"at byte {exc.start})")]) from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError([Problem(str(path), exc.lineno, exc.colno, f"not valid JSON: {exc.msg}")]) from None


def restore_from_file(world: SimWorld, path) -> None:
    """``restore`` from a file ``persist_to`` wrote. Raises ``ConfigError`` (path:line:col: message)
    for a missing, unreadable or foreign file."""
    path = Path(path)
    state = _read(path)
    try:
        restore(world, state)
    except ValueError as exc:
        raise ConfigError([Problem(str(path), 1, 1, str(exc))]) from None


def _matrix(a: np.ndarray) -> list:
    return [[float(v) for v in row] for row in np.asarray(a, dtype=float)]


def _jsonable(value: Any):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    if isinstance(value, (tuple, set)):
        return list(value)
    return str(value)


# The chemistry models keep their integration state private; these two pairs are the only places that
# read and set it, so that a saved model continues exactly from its last integration time.

def _mantle_state(m: HeatingMantle) -> dict:
    return {"temperature_c": float(m._temperature_c), "t_s": float(m._t), "relay_on": bool(m.relay_on),
            "room_temperature_c": m.room_temperature_c, "heat_capacity_j_per_k": m.heat_capacity_j_per_k,
            "loss_w_per_k": m.loss_w_per_k, "heater_power_w": m.heater_power_w}


def _mantle_from_state(clock, s: dict) -> HeatingMantle:
    m = HeatingMantle(clock, room_temperature_c=float(s["room_temperature_c"]),
                      heat_capacity_j_per_k=float(s["heat_capacity_j_per_k"]),
                      loss_w_per_k=float(s["loss_w_per_k"]), heater_power_w=float(s["heater_power_w"]),
                      temperature_c=float(s["temperature_c"]))
    m._t = float(s["t_s"])
    m._relay_on = bool(s["relay_on"])
    return m


def _gold_state(g: GoldReduction) -> dict:
    return {"stirred": bool(g.stirred), "t_s": float(g._t), "remaining": float(g._remaining),
            "k_nucleation_per_s": g.k_nucleation_per_s, "k_growth_per_s": g.k_growth_per_s,
            "stirring_factor": g.stirring_factor, "mix": dataclasses.asdict(g.mix), "temperature_c": g.temperature_c}


def _gold_from_state(clock, s: dict) -> GoldReduction:
    g = GoldReduction(clock, stirred=bool(s["stirred"]), k_nucleation_per_s=float(s["k_nucleation_per_s"]),
                      k_growth_per_s=float(s["k_growth_per_s"]), stirring_factor=float(s["stirring_factor"]),
                      start_time_s=float(s["t_s"]), mix=GoldMix(**s["mix"]) if "mix" in s else GoldMix(),
                      temperature_c=float(s.get("temperature_c", ROOM_TEMPERATURE_C)))
    g._remaining = float(s["remaining"])
    return g
