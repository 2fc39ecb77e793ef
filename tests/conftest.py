"""The ``soak`` marker: the long version of the kill/resume/fault soak runs only with ``--soak``; the
testing kit's fixtures (opt-in, as for any user: docs/testing.md), with the short names these tests use."""

import pytest

pytest_plugins = ["bt_lab.testing.fixtures"]


@pytest.fixture
def sim_clock(btlab_clock):
    return btlab_clock


@pytest.fixture
def bench(btlab_bench):
    return btlab_bench


@pytest.fixture
def lab(btlab_lab):
    return btlab_lab


@pytest.fixture
def mock_robot(btlab_robot):
    return btlab_robot


@pytest.fixture
def run_context(btlab_context):
    return btlab_context


@pytest.fixture
def sim_bench(btlab_sim_bench):
    return btlab_sim_bench


def pytest_addoption(parser):
    parser.addoption("--soak", action="store_true", default=False,
                     help="also run the long soak tests (marked soak; several minutes)")


def pytest_configure(config):
    config.addinivalue_line("markers", "soak: the long soak test; runs only with --soak")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--soak"):
        return
    skip = pytest.mark.skip(reason="the long soak: run it with --soak")
    for item in items:
        if "soak" in item.keywords:
            item.add_marker(skip)
