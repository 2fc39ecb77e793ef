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

from collections.abc import Callable
from typing import TYPE_CHECKING, cast

import py_trees

from bt_lab.config.located import ConfigError, Problem

from . import registry
from .context import Built, Recorder, RunContext

if TYPE_CHECKING:
    from bt_lab.drivers.bench import Bench
    from bt_lab.learning.library import SkillLibrary
    from bt_lab.robot.panda import Panda

    from .loader import NodeSpec

__all__ = ["build_tree", "Built", "BuildFailed", "check_builds", "unopened_context"]


class BuildFailed(ConfigError):
    """A node type's ``build`` raised, or returned something that is not a py_trees behaviour: a problem
    of the node (located where its type is written), not of the run."""

    def __init__(self, spec, message: str):
        super().__init__([Problem.at(spec.source, f"{spec.type}: {message}")])


def build_tree(spec, ctx: RunContext, loops: tuple[str, ...] = (), index: Built | None = None,
               journaled: bool = True, stand_in: Callable[[NodeSpec], py_trees.behaviour.Behaviour] | None = None,
               ) -> py_trees.behaviour.Behaviour:
    """The behaviour for ``spec`` and everything below it. ``loops`` are the enclosing loop paths;
    ``index`` (when given) gets every behaviour built, with its spec and loops. ``stand_in`` (with
    ``unopened_context``) makes the behaviour of a node whose build reads the bench, which is not open."""
    index = index if index is not None else ctx.built

    def build_child(child, child_loops, journaled: bool = True):
        return build_tree(child, ctx, tuple(child_loops), index, journaled, stand_in)

    t = registry.node_type(spec.type)
    if t is None or t.build is None:  # the loader only hands on registered types: a bug, not bad input
        raise NotImplementedError(f"no behaviour for node type {spec.type!r}")
    try:
        node = t.build(spec, ctx, tuple(loops), build_child)
    except _BenchNotOpen:
        if stand_in is None:
            raise  # the check of check_builds, below
        node = stand_in(spec)
    except ConfigError:
        raise  # a child's BuildFailed, located at the child; or the check of check_builds, below
    except Exception as exc:  # a user's factory: whatever it raised, located at its node
        raise BuildFailed(spec, f"its node type's build failed: {type(exc).__name__}: {exc}") from exc
    if not isinstance(node, py_trees.behaviour.Behaviour):
        raise BuildFailed(spec, f"its node type's build returned {type(node).__name__ if node is not None else None}"
                                ", not a py_trees behaviour")
    if index is not None:
        index.add(node, spec, loops, journaled)
        if journaled and ctx.replay is not None and index is ctx.built:
            from .replay import resumable

            return resumable(node, ctx)  # a resumed run: the node's recorded outcome, or the node
    return node


class _BenchNotOpen(Exception):
    """What a leaf meets if it reads the bench (or the skill library, or the arm) while ``check_builds``
    builds its tree (no device is open)."""


class _NoBench:
    def __getattr__(self, name: str):
        raise _BenchNotOpen(name)


def unopened_context() -> RunContext:
    """A context for building a tree without opening any device (``check_builds``, ``bt-lab show``): a
    leaf that reads its bench while it is built raises ``_BenchNotOpen``; so does one that reads the skill
    library or the arm, which are not loaded either; nothing is ticked."""
    return RunContext(bench=cast("Bench", _NoBench()), skills=cast("SkillLibrary", _NoBench()),
                      panda=cast("Panda", _NoBench()), recorder=Recorder())


def check_builds(root) -> list[Problem]:
    """Build the tree of ``root`` once, without a bench, when it uses a node type of the user's own (a
    plugin's, ``registry.BUILT_IN`` aside): a ``build`` that raises or returns no behaviour is a located
    problem before any device is opened. A leaf that reads the bench while it is built cannot be checked
    so: then nothing is said. Built-in types build from any valid spec, so a tree of them is not built."""
    if all(spec.type in registry.BUILT_IN for spec in root.walk()):
        return []
    ctx = unopened_context()
    try:
        build_tree(root, ctx)
    except BuildFailed as exc:
        return list(exc.problems)
    except _BenchNotOpen:
        return []
    return []
