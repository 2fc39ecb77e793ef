"""How wide the gripper should be when it has closed on the thing a pick leaf names.

``expected_grasp_width_m(lab, object_name)`` reads the labware model (``Lab.labware``,
``bt_lab.config.labware``: a grasp width per kind, overridable per item in the lab file's ``labware:``
section). The object a leaf names is a pose; the thing grasped there is, in this order: the item that
stands at that object (``at:``), the item whose name the object's name extends (``lid_a_on_vial`` and
``lid_a_regrasp`` are poses of ``lid_a``; ``vial_a_stand`` of ``vial_a``), or the graspable item nearest the
object's position within ``NEAR_M``. None when none is known: then only an empty hand is a missed grasp.
"""

from __future__ import annotations

import numpy as np

__all__ = ["NEAR_M", "expected_grasp_width_m"]

NEAR_M = 0.03


def expected_grasp_width_m(lab, object_name: str) -> float | None:
    """The grasp width (m) of the thing at ``object_name`` in ``lab``, or None (see the module docstring)."""
    labware = getattr(lab, "labware", None) or {}
    graspable = {name: item for name, item in labware.items() if getattr(item, "grasp_width_m", None)}
    for item in graspable.values():
        if item.at == object_name:
            return float(item.grasp_width_m)
    prefixes = [name for name in graspable if object_name.startswith(name + "_")]
    if prefixes:
        return float(graspable[max(prefixes, key=len)].grasp_width_m)
    obj = getattr(lab, "objects", {}).get(object_name)
    if obj is not None and graspable:
        where = np.asarray(obj.pose, dtype=float)[:3, 3]
        name, item = min(graspable.items(), key=lambda kv: float(np.linalg.norm(kv[1].position - where)))
        if float(np.linalg.norm(item.position - where)) <= NEAR_M:
            return float(item.grasp_width_m)
    return None
