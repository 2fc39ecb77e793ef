"""pytest fixtures of the testing kit, all named ``btlab_*`` so that they never shadow a project's own.

The plugin is opt-in: nothing is loaded into a pytest session because bt-lab is installed. Name it in the
``conftest.py`` at the top of your tests::

    pytest_plugins = ["bt_lab.testing.fixtures"]

or on the command line: ``pytest -p bt_lab.testing.fixtures``. See docs/testing.md.
"""

from __future__ import annotations

import pytest

from bt_lab.clock import SimulatedClock

from . import make_context, mock_bench

__all__ = ["btlab_clock", "btlab_lab", "btlab_bench", "btlab_robot", "btlab_context", "btlab_sim_bench"]


@pytest.fixture
def btlab_clock():
    """A simulated clock at t = 0."""
    return SimulatedClock()


@pytest.fixture(scope="session")
def btlab_lab():
    """The default simulated lab file (devices/sim_lab.yaml), loaded."""
    from bt_lab.config.lab import default_lab_path, load_lab

    return load_lab(default_lab_path())


@pytest.fixture
def btlab_bench(btlab_lab, btlab_clock):
    """A bench of mock devices for the default lab, on ``btlab_clock``, over a ``MockChemistry``
    (``btlab_bench.chemistry``)."""
    return mock_bench(btlab_lab, btlab_clock)


@pytest.fixture
def btlab_robot(btlab_bench):
    """The mock bench's ``MockRobot``."""
    return btlab_bench.robot


@pytest.fixture
def btlab_context(btlab_bench):
    """A run context over the mock bench, with mock skills and an in-memory recorder."""
    return make_context(btlab_bench)


@pytest.fixture
def btlab_sim_bench(btlab_lab, btlab_clock):
    """The real simulated lab (emulated Arduino on a pty, chemistry, rendered camera, simulated arm) on
    ``btlab_clock``; closed after the test."""
    from bt_lab.sim.lab import simulated_bench

    bench = simulated_bench(btlab_lab, btlab_clock, seed=0)
    try:
        yield bench
    finally:
        bench.close()
