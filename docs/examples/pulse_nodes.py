"""An example node type of your own: ``pulse`` switches a relay on for a time, then off.

Name this module in a protocol (``plugins: [pulse_nodes]``, the file beside the protocol), or declare it as
an entry point of your distribution in the group ``bt_lab.nodes`` (``pulse = pulse_nodes:PULSE``).
"""

from py_trees.common import Status

from bt_lab.tree.factories import leaf_class
from bt_lab.tree.leaves import BenchLeaf
from bt_lab.tree.registry import NodeType, Param, register


class PulseLeaf(BenchLeaf):
    """Starts in ``start()`` (from initialise), polls in ``poll()`` (from update), never sleeps; the runner
    jumps a simulated clock to ``work_deadline()``; ``cancel()`` leaves the relay off when interrupted."""

    action_kind = "relay"  # it changes the world: journaled as an action with a stable id

    def start(self) -> None:
        self.relay = self.bench.relays[self.spec.params["name"]]
        self.until = self.ctx.now() + float(self.spec.params["duration"])
        self.start_action(relay=self.relay.name, on=True)
        self.relay.set(True)

    def poll(self) -> Status:
        if self.ctx.now() < self.until:
            return Status.RUNNING
        self.relay.set(False)
        self.finish_action(relay=self.relay.name, on=False)
        return Status.SUCCESS

    def cancel(self) -> None:
        self.relay.set(False)

    def work_deadline(self) -> float | None:
        return self.until


PULSE = register(NodeType(
    "pulse", "action", "Switches a relay on for `duration`, then off.",
    (Param("name", "relay", required=True, doc="a relay of the lab"),
     Param("duration", "duration", required=True, positive=True, doc="how long it stays on")),
    build=leaf_class(PulseLeaf), describe="pulse {name} for {duration}",
    example="pulse: {name: heater, duration: 5 s}\n"))
