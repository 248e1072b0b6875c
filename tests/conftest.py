"""Shared fixtures: Storm's example files."""

import os

import pytest


@pytest.fixture(scope="session")
def storm_files():
    stormpy = pytest.importorskip("stormpy")
    return os.path.join(os.path.dirname(stormpy.__file__), "examples", "files")
