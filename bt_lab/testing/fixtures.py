"""pytest fixtures of the testing kit. Loaded automatically (a ``pytest11`` plugin) once bt-lab is
installed; or name it in ``conftest.py``: ``pytest_plugins = ["bt_lab.testing.fixtures"]``."""

from __future__ import annotations

import pytest

from bt_lab.clock import SimulatedClock

from . import make_context, mock_bench


@pytest.fixture
def sim_clock():
    """A simulated clock at t = 0."""
    return SimulatedClock()


@pytest.fixture(scope="session")
def lab():
    """The default simulated lab file, loaded."""
    from bt_lab.config.lab import default_lab_path, load_lab

    return load_lab(default_lab_path())


@pytest.fixture
def bench(lab, sim_clock):
    """A bench of mock devices for the default lab, on ``sim_clock``."""
    return mock_bench(lab, sim_clock)


@pytest.fixture
def mock_robot(bench):
    return bench.robot


@pytest.fixture
def run_context(bench):
    """A run context over the mock bench, with mock skills and an in-memory recorder."""
    return make_context(bench)


@pytest.fixture
def sim_bench(lab, sim_clock):
    """The real simulated lab (emulated Arduino on a pty, chemistry, rendered camera, simulated arm) on
    ``sim_clock``; closed after the test."""
    from bt_lab.sim.lab import simulated_bench

    bench = simulated_bench(lab, sim_clock, seed=0)
    try:
        yield bench
    finally:
        bench.close()
