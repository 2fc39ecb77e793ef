"""The ``soak`` marker: the long version of the kill/resume/fault soak runs only with ``--soak``."""

import pytest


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
