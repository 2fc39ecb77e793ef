"""The bench: every device of a lab, by name, behind the drivers' interfaces.

A ``Bench`` is what the behaviour-tree leaves talk to. ``bt_lab.sim.lab.simulated_bench`` builds one
from a lab file with simulated devices (the emulated Arduino on a real pty, the chemistry models, the
rendered camera, the simulated arm); ``bt_lab.run.bench.real_bench`` builds one with the real drivers.
Leaves never touch a serial port or a vendor library themselves.

The seams are typed Protocols (structural: a device satisfies one by having its methods, whatever it
derives from): ``Arm`` (what a robot backend, ``bt_lab.robot.backends.base.RobotBackend``, offers the
bench and the leaves, so that this layer need not import the robot layer), ``Board`` (the Arduino),
``Relay``, ``DispenserLike``, ``ProbeLike`` and ``CameraLike``. The drivers' abstract bases (``Probe``,
``Camera``) carry behaviour; the Protocols only say what the bench needs. The simulated bench is a
``bt_lab.sim.lab.SimBench``: the sim-only parts (its ``world``, its ``faults``) are there, typed, and
nowhere else.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from bt_lab.clock import Clock

from .probes.base import Reading

if TYPE_CHECKING:
    from bt_lab.config.lab import Lab

__all__ = ["Arm", "Bench", "Board", "CameraLike", "DispenserLike", "MotionReport", "ProbeLike", "Relay",
           "RelaySwitch", "SpillLike"]


class MotionReport(Protocol):
    """What an arm's ``poll()`` says (``bt_lab.robot.backends.base.MotionStatus``: its ``state`` a
    ``MotionState``, whose name is "running", "done", "failed" or "idle"), and why it failed."""

    @property
    def state(self) -> object: ...
    @property
    def reason(self) -> str: ...
    @property
    def running(self) -> bool: ...
    @property
    def done(self) -> bool: ...


class Arm(Protocol):
    """The arm as the bench and the leaves use it: never blocks (docs/robots.md)."""

    def q(self) -> np.ndarray: ...
    def start(self, plan_or_joint_path: Any, events: Sequence[tuple[int, str]] = ()) -> None: ...
    def poll(self) -> MotionReport: ...
    def next_deadline(self) -> float | None: ...
    def stop(self) -> None: ...
    def close(self) -> None: ...
    def expect_grasp(self, width_m: float | None) -> None: ...


class Board(Protocol):
    """The valve and relay board (``bt_lab.drivers.arduino.Arduino``)."""

    def set_relay(self, channel: int, on: bool) -> None: ...
    def open_valve(self, channel: int, ms: int) -> None: ...
    def close_valve(self, channel: int) -> None: ...
    def all_off(self) -> None: ...
    def status(self) -> dict: ...
    def close(self) -> None: ...


class Relay(Protocol):
    """A named relay channel (``RelaySwitch``)."""

    name: str
    state: bool | None

    def set(self, on: bool) -> None: ...
    def confirmed(self) -> bool | None: ...


class DispenserLike(Protocol):
    """A reagent's dispenser (``bt_lab.drivers.dispenser.Dispenser``): start, poll, cancel, never blocking.
    ``fill_ml`` is the reservoir's tracked fill, ``last_volume_ml`` what the current or last dose delivered,
    and ``on_valve`` (None, or ``on_valve(event, **fields)``) hears each valve opening and closing."""

    fill_ml: float
    last_volume_ml: float
    on_valve: Callable[..., None] | None

    @property
    def busy(self) -> bool: ...
    def start(self, volume_ml: float) -> None: ...
    def poll(self) -> bool: ...
    def cancel(self) -> float: ...
    def next_deadline(self) -> float | None: ...


class ProbeLike(Protocol):
    """A probe read by request/poll (``bt_lab.drivers.probes.base.Probe``)."""

    def request(self) -> None: ...
    def poll(self) -> Reading | None: ...
    def cancel(self) -> None: ...
    def next_deadline(self) -> float | None: ...


class CameraLike(Protocol):
    """A colour camera (``bt_lab.drivers.cameras.base.Camera``)."""

    def capture(self) -> np.ndarray: ...


class SpillLike(Protocol):
    """Liquid that went nowhere, as a bench saw it (``bt_lab.sim.world.Spill``): ``contents`` (mL by
    reagent) at clock time ``time_s``, from ``source`` (a dispenser's reagent or a container), and why."""

    @property
    def time_s(self) -> float: ...
    @property
    def contents(self) -> Mapping[str, float]: ...
    @property
    def source(self) -> str: ...
    @property
    def reason(self) -> str: ...


class RelaySwitch:
    """A named relay channel on the Arduino: ``set(on)`` and ``state`` (as last confirmed by the board)."""

    def __init__(self, name: str, channel: int, arduino: Board):
        self.name = name
        self.channel = channel
        self._arduino = arduino
        self.state: bool | None = None

    def set(self, on: bool) -> None:
        self._arduino.set_relay(self.channel, bool(on))
        self.state = bool(on)

    def confirmed(self) -> bool | None:
        """The relay's state as the board reports it (a status round trip)."""
        relays = self._arduino.status()["relays"]
        self.state = bool(relays[self.channel])
        return self.state


@dataclass
class Bench:
    """The devices of one lab. ``dispensers`` by reagent, ``relays``/``probes`` by name, ``vials`` maps a
    vial name to its click point (x, y) in the camera image. A simulated bench (``bt_lab.sim.lab.SimBench``)
    adds its world and its faults."""

    lab: Lab
    clock: Clock
    robot: Arm | None
    arduino: Board | None = None
    dispensers: dict[str, DispenserLike] = field(default_factory=dict)
    relays: dict[str, Relay] = field(default_factory=dict)
    probes: dict[str, ProbeLike] = field(default_factory=dict)
    camera: CameraLike | None = None
    vials: dict[str, tuple[int, int]] = field(default_factory=dict)
    _closers: list[Callable[[], None]] = field(default_factory=list)

    def make_safe(self) -> list[str]:
        """Heater and every relay off, every valve closed, the arm stopped. Each step is tried even when
        another fails (a lost device must not keep the heater on). Returns what was made safe, with a
        note for each step that failed."""
        done: list[str] = []

        def attempt(what: str, fn: Callable[[], object]) -> None:
            try:
                fn()
                done.append(what)
            except Exception as exc:  # the bench must be made as safe as it can be, whatever failed
                done.append(f"{what} FAILED: {exc}")

        for reagent, dispenser in self.dispensers.items():
            attempt(f"dispenser {reagent} stopped", dispenser.cancel)
        if self.arduino is not None:
            attempt("valves closed and relays off (all_off)", self.arduino.all_off)
            off = "FAILED" not in done[-1]
            for relay in self.relays.values():
                relay.state = False if off else None  # None: not known, the board did not confirm
        if self.robot is not None:
            attempt("arm stopped", self.robot.stop)
        return done

    def spills(self) -> Sequence[SpillLike]:
        """Every spill this bench has seen so far, oldest first. A real bench has no sensor for liquid that
        went nowhere: none. A simulated bench (``SimBench``) answers from its world."""
        return ()

    def on_close(self, fn: Callable[[], None]) -> None:
        self._closers.append(fn)

    def close(self, make_safe: bool = True) -> None:
        """Make safe (unless the caller just did), then release every device (in reverse order of
        opening)."""
        if make_safe:
            self.make_safe()
        for fn in reversed(self._closers):
            try:
                fn()
            except Exception:
                pass
        self._closers.clear()
