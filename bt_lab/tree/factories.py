"""How each built-in node type becomes a py_trees behaviour: the ``build`` of its registry record.

A factory is ``build(spec, ctx, loops, build_child) -> behaviour``: ``spec`` is the node's ``NodeSpec``,
``ctx`` the ``RunContext``, ``loops`` the paths of the enclosing loop nodes (for stable action ids), and
``build_child(child_spec, loops, journaled=True)`` builds a child with the same context (a condition a
node holds as a parameter, ``until``/``while``, is built with ``journaled=False``: its outcome is the
node's business, not the journal's). The behaviour
modules are imported when a tree is built, not when the registry is read (``bt-lab validate`` stays quick).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["leaf", "leaf_class", "sequence", "selector", "parallel", "retry", "repeat", "timeout", "invert", "guard",
           "wait", "titrate"]

BuildChild = Callable[[Any, tuple], Any]


def leaf(class_name: str):
    """The factory of a leaf whose class, in ``bt_lab.tree.leaves``, takes ``(spec, ctx, loops)``."""

    def build(spec, ctx, loops: tuple, build_child: BuildChild):
        from . import leaves

        return getattr(leaves, class_name)(spec, ctx, loops)

    build.__qualname__ = f"leaf({class_name})"
    return build


def leaf_class(cls: Any):
    """The factory of a leaf class of your own that takes ``(spec, ctx, loops)`` (a ``leaves.BenchLeaf``).
    Raises TypeError for a class that is not a py_trees behaviour (so that a plugin's registration fails
    where the protocol names it, before anything runs)."""
    import py_trees

    if not (isinstance(cls, type) and issubclass(cls, py_trees.behaviour.Behaviour)):
        name = getattr(cls, "__name__", repr(cls))
        raise TypeError(f"leaf_class({name}): {name} is not a py_trees Behaviour (subclass "
                        "bt_lab.tree.leaves.BenchLeaf)")

    leaf: Any = cls  # a BenchLeaf takes (spec, ctx, loops)

    def build(spec, ctx, loops: tuple, build_child: BuildChild):
        return leaf(spec, ctx, loops)

    build.__qualname__ = f"leaf_class({cls.__name__})"
    return build


def _kids(spec, loops, build_child):
    return [build_child(c, loops) for c in spec.children]


def sequence(spec, ctx, loops, build_child):
    import py_trees

    return py_trees.composites.Sequence(spec.name, memory=bool(spec.params.get("memory", True)),
                                        children=_kids(spec, loops, build_child))


def selector(spec, ctx, loops, build_child):
    import py_trees

    return py_trees.composites.Selector(spec.name, memory=bool(spec.params.get("memory", True)),
                                        children=_kids(spec, loops, build_child))


def parallel(spec, ctx, loops, build_child):
    import py_trees

    policy = (py_trees.common.ParallelPolicy.SuccessOnOne() if spec.params.get("policy") == "one"
              else py_trees.common.ParallelPolicy.SuccessOnAll(synchronise=True))
    return py_trees.composites.Parallel(spec.name, policy=policy, children=_kids(spec, loops, build_child))


def retry(spec, ctx, loops, build_child):
    from . import control

    p = spec.params
    return control.Retry(spec.name, build_child(spec.children[0], loops + (spec.path,)), ctx, spec.path,
                         p["times"], p.get("pause") or 0.0)


def repeat(spec, ctx, loops, build_child):
    from . import control

    p = spec.params
    body = build_child(spec.children[0], loops + (spec.path,))
    if p.get("until") is None:
        return control.Repeat(spec.name, body, ctx, spec.path, p["times"])
    return control.RepeatUntil(spec.name, body, ctx, build_child(p["until"], loops, journaled=False), spec.path,
                               p.get("at_most"), loops=loops)


def timeout(spec, ctx, loops, build_child):
    from . import control

    return control.ClockTimeout(spec.name, build_child(spec.children[0], loops), ctx, spec.params["duration"])


def invert(spec, ctx, loops, build_child):
    import py_trees

    return py_trees.decorators.Inverter(spec.name, build_child(spec.children[0], loops))


def guard(spec, ctx, loops, build_child):
    from . import control

    return control.Guard(spec.name, build_child(spec.children[0], loops), ctx,
                         build_child(spec.params["while"], loops, journaled=False))


def wait(spec, ctx, loops, build_child):
    cond = spec.params.get("until")
    if cond is None:
        from . import leaves

        return leaves.WaitLeaf(spec, ctx, loops)
    from . import control

    return control.WaitUntil(spec, ctx, loops, build_child(cond, loops, journaled=False))


def titrate(spec, ctx, loops, build_child):
    from . import titrate as titration

    return titration.build(spec, ctx, loops, build_child)
