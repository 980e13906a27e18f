"""Shared fixtures: one robot model per test session (loading Talos costs ~0.1 s)."""

import pytest

from controller import load_robot


@pytest.fixture(scope="session")
def robot():
    return load_robot()
