"""bt_lab.config: the bottom layer. Located YAML loading, units, and the lab-file model.

Imports only numpy, ruamel.yaml and pint (pint on first need: ``ureg`` is made when first used).
"""

from typing import Any

from bt_lab.config.lab import Lab, load_lab
from bt_lab.config.located import ConfigError, Mark, Problem, Problems, load_yaml
from bt_lab.config.units import QuantityError, parse_ph, parse_quantity

__all__ = [
    "ConfigError", "Mark", "Problem", "Problems", "load_yaml",
    "QuantityError", "parse_quantity", "parse_ph", "ureg",
    "Lab", "load_lab",
]


def __getattr__(name: str) -> Any:
    if name == "ureg":  # the unit registry, built on first use (bt_lab.config.units)
        from bt_lab.config import units

        return units.ureg
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
