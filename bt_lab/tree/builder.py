"""From a validated protocol (``loader.NodeSpec`` tree) to a py_trees tree of bt-lab behaviours.

Each node type of the registry maps to one behaviour class here. The loader has already checked names,
units and structure, so building never fails on user input; what can still fail (a skill that cannot be
planned, a device error) fails at run time inside the leaf, with its reason.
"""

from __future__ import annotations

import py_trees

from . import control, leaves
from .context import RunContext

__all__ = ["build_tree", "LEAF_TYPES", "behaviours_by_path"]

SKILLS = ("pick", "place", "pour", "predispense", "postdispense", "stirrer", "view")
LEAF_TYPES = {
    "dispense": leaves.DispenseLeaf,
    "relay": leaves.RelayLeaf,
    "capture": leaves.CaptureLeaf,
    "measure": leaves.MeasureLeaf,
    "elapsed": leaves.ElapsedCondition,
    "temperature_at_least": leaves.ThresholdCondition,
    "temperature_below": leaves.ThresholdCondition,
    "ph_at_least": leaves.ThresholdCondition,
    "ph_below": leaves.ThresholdCondition,
    "colour_changed": leaves.ColourChanged,
    **{name: leaves.SkillLeaf for name in SKILLS},
}


def build_tree(spec, ctx: RunContext, loops: tuple[str, ...] = ()) -> py_trees.behaviour.Behaviour:
    """The behaviour for ``spec`` and everything below it. ``loops`` are the enclosing loop paths."""
    t = spec.type
    p = spec.params
    children = [build_tree(c, ctx, loops) for c in spec.children] if spec.kind == "composite" else None
    if t == "sequence":
        node = py_trees.composites.Sequence(spec.name, memory=bool(p.get("memory", True)), children=children)
    elif t == "selector":
        node = py_trees.composites.Selector(spec.name, memory=bool(p.get("memory", True)), children=children)
    elif t == "parallel":
        policy = (py_trees.common.ParallelPolicy.SuccessOnOne() if p.get("policy") == "one"
                  else py_trees.common.ParallelPolicy.SuccessOnAll(synchronise=True))
        node = py_trees.composites.Parallel(spec.name, policy=policy, children=children)
    elif t == "retry":
        node = control.Retry(spec.name, build_tree(spec.children[0], ctx, loops + (spec.path,)), ctx,
                             spec.path, p["times"], p.get("pause") or 0.0)
    elif t == "repeat" and p.get("until") is None:
        node = control.Repeat(spec.name, build_tree(spec.children[0], ctx, loops + (spec.path,)), ctx,
                              spec.path, p["times"])
    elif t == "repeat":
        node = control.RepeatUntil(spec.name, build_tree(spec.children[0], ctx, loops + (spec.path,)), ctx,
                                   build_tree(p["until"], ctx, loops), spec.path, p.get("at_most"))
    elif t == "timeout":
        node = control.ClockTimeout(spec.name, build_tree(spec.children[0], ctx, loops), ctx, p["duration"])
    elif t == "invert":
        node = py_trees.decorators.Inverter(spec.name, build_tree(spec.children[0], ctx, loops))
    elif t == "guard":
        node = control.Guard(spec.name, build_tree(spec.children[0], ctx, loops), ctx,
                             build_tree(p["while"], ctx, loops))
    elif t == "wait":
        cond = p.get("until")
        node = leaves.WaitLeaf(spec, ctx, loops, condition=build_tree(cond, ctx, loops) if cond else None)
    elif t in LEAF_TYPES:
        node = LEAF_TYPES[t](spec, ctx, loops)
    else:  # the registry and this table disagree: a bug, not bad input
        raise NotImplementedError(f"no behaviour for node type {t!r}")
    node.bt_spec = spec
    node.bt_loops = loops
    return node


def behaviours_by_path(root: py_trees.behaviour.Behaviour) -> dict[str, py_trees.behaviour.Behaviour]:
    """Every behaviour of the tree (condition behaviours held by decorators included), by tree path."""
    out = {}

    def visit(node):
        spec = getattr(node, "bt_spec", None)
        if spec is not None:
            out[spec.path] = node
        cond = getattr(node, "condition", None)
        if isinstance(cond, py_trees.behaviour.Behaviour):
            visit(cond)
        for child in node.children:
            visit(child)

    visit(root)
    return out
