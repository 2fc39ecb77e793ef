"""A testing kit for people who write their own leaves and protocols (see docs/testing.md).

- mocks of every device and of the robot, recording the calls made to them (``mocks``);
- ``mock_bench(lab)``: a bench of mocks for a lab file; ``simulated_lab``: the real simulated lab;
- ``tick_until(behaviour, clock)``: tick a leaf or a tree on the simulated clock until it ends;
- pytest fixtures (``bt_lab.testing.fixtures``, loaded automatically as a pytest plugin once bt-lab is
  installed): ``sim_clock``, ``lab``, ``bench`` (mocks), ``mock_robot``, ``run_context``, ``sim_bench``.
"""

from .helpers import TickError, TickFailed, TickTimeout, node_path, tick_until
from .mocks import (
    MockArduino,
    MockBench,
    MockCamera,
    MockChemistry,
    MockDispenser,
    MockProbe,
    MockRelay,
    MockRobot,
    MockSkill,
    MockSkillLibrary,
    MotionStub,
    mock_bench,
)

__all__ = [
    "MockArduino",
    "MockBench",
    "MockCamera",
    "MockChemistry",
    "MockDispenser",
    "MockProbe",
    "MockRelay",
    "MockRobot",
    "MockSkill",
    "MockSkillLibrary",
    "MotionStub",
    "TickError",
    "TickFailed",
    "TickTimeout",
    "mock_bench",
    "make_context",
    "node_path",
    "tick_until",
]


def make_context(bench, skills=None, recorder=None):
    """A ``RunContext`` over ``bench`` with ``skills`` (default: mock skills for the paper's eight, telling a
    mock bench's chemistry what they were planned for) and a recorder that keeps events in memory
    (``ctx.recorder.events``)."""
    from bt_lab.tree.context import Recorder, RunContext

    if skills is None:
        from bt_lab.tree.registry import library_skill_names

        chemistry = getattr(bench, "chemistry", None)  # a mock bench's: the view skill tells it what is in view
        listener = chemistry.skill_planned if chemistry is not None else None
        skills = MockSkillLibrary({n: MockSkill(n, listener=listener) for n in library_skill_names()})
    return RunContext(bench=bench, skills=skills, panda=None, recorder=recorder or Recorder(),
                      start_time=bench.clock.now())
