"""bt_lab.config: the bottom layer. Located YAML loading, units, and the lab-file model.

Imports only numpy, ruamel.yaml and pint.
"""

from bt_lab.config.lab import Lab, load_lab
from bt_lab.config.located import ConfigError, Mark, Problem, Problems, load_yaml
from bt_lab.config.units import QuantityError, parse_ph, parse_quantity, ureg

__all__ = [
    "ConfigError", "Mark", "Problem", "Problems", "load_yaml",
    "QuantityError", "parse_quantity", "parse_ph", "ureg",
    "Lab", "load_lab",
]
