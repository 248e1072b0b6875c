"""Shared fixtures: Storm's example files, and the opt-in `--heavy` marker."""

import os

import pytest


def pytest_addoption(parser):
    parser.addoption("--heavy", action="store_true", help="run paper-scale tests")


def pytest_configure(config):
    config.addinivalue_line("markers", "heavy: paper-scale test (run with --heavy)")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--heavy"):
        return
    skip = pytest.mark.skip(reason="paper-scale; run with --heavy")
    for item in items:
        if "heavy" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def storm_files():
    stormpy = pytest.importorskip("stormpy")
    return os.path.join(os.path.dirname(stormpy.__file__), "examples", "files")
