"""The bench: every device of a lab, by name, behind the drivers' interfaces.

A ``Bench`` is what the behaviour-tree leaves talk to. ``bt_lab.sim.lab.simulated_bench`` builds one
from a lab file with simulated devices (the emulated Arduino on a real pty, the chemistry models, the
rendered camera, the simulated arm); ``bt_lab.run.bench.real_bench`` builds one with the real drivers.
Leaves never touch a serial port or a vendor library themselves.

The robot backend is duck-typed (``bt_lab.robot.backend.RobotBackend``: ``q()``, ``start()``, ``poll()``,
``next_deadline()``, ``stop()``) so that this layer need not import the robot layer.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

__all__ = ["Bench", "RelaySwitch"]


class RelaySwitch:
    """A named relay channel on the Arduino: ``set(on)`` and ``state`` (as last confirmed by the board)."""

    def __init__(self, name: str, channel: int, arduino):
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
    vial name to its click point (x, y) in the camera image. ``faults`` maps a fault name to a callable
    that injects it (simulated benches only)."""

    lab: Any
    clock: Any
    robot: Any
    arduino: Any = None
    dispensers: dict[str, Any] = field(default_factory=dict)
    relays: dict[str, RelaySwitch] = field(default_factory=dict)
    probes: dict[str, Any] = field(default_factory=dict)
    camera: Any = None
    vials: dict[str, tuple[int, int]] = field(default_factory=dict)
    faults: dict[str, Callable[[], None]] = field(default_factory=dict)
    world: Any = None  # the simulated world, when there is one
    _closers: list[Callable[[], None]] = field(default_factory=list)

    def make_safe(self) -> list[str]:
        """Heater and every relay off, every valve closed, the arm stopped. Each step is tried even when
        another fails (a lost device must not keep the heater on). Returns what was made safe, with a
        note for each step that failed."""
        done: list[str] = []

        def attempt(what: str, fn: Callable[[], None]) -> None:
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
