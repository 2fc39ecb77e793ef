"""pH and temperature probes: the interface (``base``), one module per vendor (``godirect``), and the factory
``make_probe`` over the table ``PROBE_DRIVERS``.

A real lab file's probe names a ``driver`` and a ``kind``; adding a vendor is one module with its
``PhProbe``/``TemperatureProbe`` subclasses and one row here (the driver name also goes into
``bt_lab.config.lab.PROBE_DRIVERS``, the lab file's vocabulary; a test keeps them in step). The
simulated probes (driver ``sim``) are ``bt_lab.sim.probes``, built by ``bt_lab.sim.lab``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .base import Probe
from .godirect import GoDirectPhProbe, GoDirectTemperatureProbe

if TYPE_CHECKING:
    from bt_lab.config.lab import Probe as LabProbe

__all__ = ["PROBE_DRIVERS", "make_probe"]

#: A real probe's ``driver`` -> its class for each ``kind``; each takes ``device``, ``clock`` and ``name``.
PROBE_DRIVERS: dict[str, dict[str, type[Probe]]] = {
    "godirect": {"ph": GoDirectPhProbe, "temperature": GoDirectTemperatureProbe},
}


def make_probe(p: LabProbe, clock) -> Probe:
    """The real probe a lab file's ``probes`` entry names, not yet open. ``ValueError`` for a driver (or
    kind) not in the table."""
    kinds = PROBE_DRIVERS.get(p.driver)
    if kinds is None:
        raise ValueError(f"probe {p.name}: driver {p.driver!r} is not a real driver (a real lab uses godirect)")
    cls = kinds.get(p.kind)
    if cls is None:
        raise ValueError(f"probe {p.name}: driver {p.driver!r} has no {p.kind!r} probe (it has {', '.join(kinds)})")
    return cls(device=p.device, clock=clock, name=p.name)  # type: ignore[call-arg]
