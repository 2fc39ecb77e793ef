"""From a validated protocol (``loader.NodeSpec`` tree) to a py_trees tree of bt-lab behaviours.

Each node type's registry record carries its ``build`` factory (``bt_lab.tree.factories`` for the built-in
ones); this module only walks the spec tree and looks the type up. The loader has already checked names,
units and structure, so building never fails on user input; what can still fail (a skill that cannot be
planned, a device error) fails at run time inside the leaf, with its reason.

Every behaviour built for a protocol node is entered in the run's index (``ctx.built``, a
``context.Built``): its spec and enclosing loops, so that nothing is stuck onto the behaviour; the journal
and resume look nodes up there. Wrapper behaviours a factory adds inside a node are not entered. On resume
(``ctx.replay``), each journaled node is returned behind its gate (``replay.resumable``), which takes the
node's recorded outcome instead of ticking it.
"""

from __future__ import annotations

import py_trees

from . import registry
from .context import Built, RunContext

__all__ = ["build_tree", "Built"]


def build_tree(spec, ctx: RunContext, loops: tuple[str, ...] = (), index: Built | None = None,
               journaled: bool = True) -> py_trees.behaviour.Behaviour:
    """The behaviour for ``spec`` and everything below it. ``loops`` are the enclosing loop paths;
    ``index`` (when given) gets every behaviour built, with its spec and loops."""
    index = index if index is not None else ctx.built

    def build_child(child, child_loops, journaled: bool = True):
        return build_tree(child, ctx, tuple(child_loops), index, journaled)

    t = registry.node_type(spec.type)
    if t is None or t.build is None:  # the loader only hands on registered types: a bug, not bad input
        raise NotImplementedError(f"no behaviour for node type {spec.type!r}")
    node = t.build(spec, ctx, tuple(loops), build_child)
    if index is not None:
        index.add(node, spec, loops, journaled)
        if journaled and ctx.replay is not None and index is ctx.built:
            from .replay import resumable

            return resumable(node, ctx)  # a resumed run: the node's recorded outcome, or the node
    return node
