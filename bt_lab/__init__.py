"""bt-lab: a behaviour-tree protocol engine for robotic chemistry."""

__version__ = "0.1.0"
