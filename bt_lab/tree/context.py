"""What every leaf of a running protocol shares: the bench, the skills, the clock and the recorder.

``Recorder`` is the leaves' one way to report: actions that change the world (a dispense, a relay
switch, a motion, an image) start and finish with a stable ``action_id`` (the node's tree path plus the
loop counters of the loops around it), and measurements are recorded as they are taken. Every report is
a typed journal event (``bt_lab.run.events``, the journal's schema) handed to ``emit``, which keeps it and
publishes it to the recorder's subscribers (``subscribe``). The run layer's journal implements it;
``Recorder`` itself only keeps them in memory (handy for tests).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from bt_lab.config.lab import Timing
from bt_lab.run import events as ev

if TYPE_CHECKING:
    from bt_lab.drivers.bench import Bench
    from bt_lab.learning.library import SkillLibrary
    from bt_lab.robot.panda import Panda

    from .replay import Replay

__all__ = ["Recorder", "RunContext", "Built", "Placed", "NodeLine", "HasDeadline", "next_deadline_of"]

#: a subscriber of the event stream: called with each event as it is recorded
Subscriber = Callable[[ev.Event], None]


class Recorder:
    """Receives what a run does. Subclasses write it somewhere; this one keeps it in ``events`` (each
    event's JSON dict, as the journal would have it but without ``time``).

    ``subscribe(callback)`` adds a subscriber to the event stream (Bluesky's documents, in spirit): every
    event emitted is handed to every subscriber (that takes its type), in the order they subscribed, after
    it was recorded. It returns the function that unsubscribes it. A subscriber that raises fails the call
    that emitted."""

    def __init__(self):
        self.events: list[dict] = []
        self._subscribers: list[tuple[Subscriber, tuple[type, ...] | None]] = []
        self._wants_nodes = False  # whether a subscriber takes node_finished events

    # -- the stream ---------------------------------------------------------------------------------------
    def subscribe(self, callback: Subscriber, only: tuple[type, ...] | None = None) -> Callable[[], None]:
        """Hand ``callback`` every event from now on, or only those of the types in ``only`` (a data file
        wants a few: a ``node_finished`` a tick for every node is none of its business). Returns the
        function that unsubscribes it."""
        entry = (callback, only)
        self._subscribers.append(entry)
        self._wants_nodes = self._wants_nodes or only is None or ev.NodeFinished in only

        def unsubscribe() -> None:
            if entry in self._subscribers:
                self._subscribers.remove(entry)
            self._wants_nodes = any(o is None or ev.NodeFinished in o for _, o in self._subscribers)

        return unsubscribe

    def publish(self, event: ev.Event) -> None:
        for callback, only in list(self._subscribers):
            if only is None or isinstance(event, only):
                callback(event)

    def emit(self, event: ev.Event) -> ev.Event:
        """Record ``event`` and hand it to the subscribers; returns it as recorded."""
        self.events.append(event.to_json())
        self.publish(event)
        return event

    def event(self, event: str, **fields: Any) -> None:
        """The old way to record: the event named ``event`` with ``fields`` (``events.build``: an unknown
        name or field raises ``events.EventError``). New code calls ``emit(events.X(...))``."""
        self.emit(ev.build(event, **fields))

    def node_finished(self, **fields: Any) -> None:
        """A node ended (SUCCESS/FAILURE). Not a world change: a journal may hold these lines back until
        ``flush()``, which the runner calls after every tick."""
        self.emit(ev.NodeFinished(**fields))

    def node_finished_line(self, line: NodeLine, node_id: str, status: str, reason: str = "") -> None:
        """A journaled node ended: ``line`` is what its lines share (made once per node), ``node_id`` its
        id this round, ``status`` SUCCESS or FAILURE, ``reason`` why it failed ("" for none). A journal
        writes it from ``line``'s text; this one records it as ``node_finished``."""
        self.node_finished(node_id=node_id, path=line.path, node=line.node, name=line.name, status=status,
                           **({"reason": reason} if reason else {}))

    def flush(self) -> None:
        """Write out whatever is held back (see ``node_finished``)."""

    # -- what leaves report -------------------------------------------------------------------------------
    def action_started(self, action_id: str, kind: str, own: Mapping[str, Any] | None = None,
                       **fields: Any) -> None:
        """``own``: fields the schema lacks, of a user node type's action (``events.with_own``)."""
        self.emit(ev.with_own(ev.build("action_started", action_id=action_id, kind=kind, **fields), own))

    def action_finished(self, action_id: str, kind: str, ok: bool = True, own: Mapping[str, Any] | None = None,
                        **fields: Any) -> None:
        self.emit(ev.with_own(ev.build("action_finished", action_id=action_id, kind=kind, ok=ok, **fields), own))

    def measurement(self, kind: str, value: float, **fields: Any) -> None:
        self.emit(ev.build("measurement", kind=kind, value=value, **fields))

    def motion(self, action_id: str, joint_path, events=(), **fields: Any) -> str | None:
        """Keep a motion's joint path (N, 7) as it is sent to the arm; returns where it went."""
        self.emit(ev.build("motion_path", action_id=action_id, rows=len(joint_path), events=list(events),
                           **fields))
        return None

    def image(self, name: str, image, **fields: Any) -> str | None:
        """Store an image; returns where it went (None when it is not stored)."""
        self.emit(ev.build("image", name=name, **fields))
        return None


@runtime_checkable
class HasDeadline(Protocol):
    """A behaviour that knows when it next needs a tick (a wait's end, a valve's closing, a probe's answer);
    None: no deadline of its own. The runner jumps a simulated clock to the earliest one."""

    def next_deadline(self) -> float | None: ...


def next_deadline_of(node) -> float | None:
    """``node``'s deadline when it has one (``HasDeadline``), else None."""
    return node.next_deadline() if isinstance(node, HasDeadline) else None


_text = json.encoder.encode_basestring_ascii  # a str as json.dumps writes it


@dataclass(frozen=True)
class NodeLine:
    """What every ``node_finished`` line of one node shares: its path, type and name, and ``text``, those
    fields as the journal writes them (``, "path": ..., "node": ..., "name": ...``), made once."""

    path: str
    node: str
    name: str
    text: str

    @classmethod
    def of(cls, spec, name: str) -> NodeLine:
        path, node = str(spec.path), str(spec.type)
        return cls(path, node, name, f', "path": {_text(path)}, "node": {_text(node)}, "name": {_text(name)}')


@dataclass(frozen=True)
class Placed:
    """Where a behaviour stands in the protocol: its node (a ``NodeSpec``) and the paths of the loops
    around it (for its stable id)."""

    spec: Any
    loops: tuple[str, ...]
    journaled: bool = True  # False: a condition a node holds (until/while), not journaled nor replayed


class Built:
    """The behaviours built for a protocol's nodes (held conditions included), each with its ``Placed``."""

    def __init__(self) -> None:
        self._placed: dict[int, tuple[Any, Placed]] = {}

    def add(self, node, spec, loops, journaled: bool = True) -> None:
        self._placed[id(node)] = (node, Placed(spec, tuple(loops), journaled))

    def of(self, node) -> Placed | None:
        entry = self._placed.get(id(node))
        return entry[1] if entry is not None else None

    def __iter__(self):
        return iter(self._placed.values())

    def __len__(self) -> int:
        return len(self._placed)

    def by_path(self) -> dict[str, Any]:
        return {placed.spec.path: node for node, placed in self._placed.values()}


_TIMING = Timing()  # the defaults: config.lab's, the one place they are written


@dataclass
class RunContext:
    """Shared by the leaves of one run. ``rounds`` holds the current round of every loop node, by path."""

    bench: Bench
    skills: SkillLibrary | None  # None: plans nothing (builder.unopened_context: reading it is "not open")
    panda: Panda | None
    recorder: Recorder = field(default_factory=Recorder)
    start_time: float = 0.0
    rounds: dict[str, int] = field(default_factory=dict)
    plans: dict[str, Any] = field(default_factory=dict)  # pre-flight plans by leaf path
    colours: dict[str, list[tuple[float, tuple[float, float, float]]]] = field(default_factory=dict)
    dispensed_ml: dict[str, float] = field(default_factory=dict)
    readings: dict[str, tuple[float, float]] = field(default_factory=dict)  # probe -> (time, value)
    #: The run's policy constants: the lab file's ``timing:`` (``config.lab.Timing``, whose defaults these
    #: are; a run's session passes the lab's, a test may pass its own):
    #: a condition a ``wait``/``guard`` watches is read again every ``probe_poll_s`` seconds of the clock;
    probe_poll_s: float = _TIMING.probe_poll_s
    #: a probe that gives no reading within ``probe_timeout_s`` fails its leaf;
    probe_timeout_s: float = _TIMING.probe_timeout_s
    #: a reading taken since the last world change and at most ``reading_fresh_s`` old is used by a
    #: condition as it is (the ``measure`` of a titration round), instead of reading the probe again
    reading_fresh_s: float = _TIMING.reading_fresh_s
    last_change: float = float("-inf")  # clock time of the last action that changed the world
    replay: Replay | None = None  # when the run is resumed
    pausing: bool = False  # set on the first Ctrl-C: leaves defer starting new actions
    #: checks a motion a leaf re-plans at run time: ``guard(path, plan, object)`` -> None or the refusal
    geometry_guard: Any = None
    #: every behaviour the builder made for a node of the protocol, with its spec and loops
    built: Built = field(default_factory=Built)
    instrumented: set[int] = field(default_factory=set)  # ids of the behaviours that journal their outcome

    @property
    def clock(self):
        return self.bench.clock

    def now(self) -> float:
        return self.bench.clock.now()

    def action_id(self, path: str, loops: tuple[str, ...]) -> str:
        """``path`` plus the rounds of the enclosing loops, e.g. ``root/10/do/0#r3``."""
        if not loops:
            return path
        return path + "#" + ".".join(f"r{self.rounds.get(p, 0)}" for p in loops)
