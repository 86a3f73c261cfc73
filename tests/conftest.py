"""Shared fixtures: robot models are expensive to build, so build each once per session."""

from __future__ import annotations

import pytest

from estimator import load_robot


@pytest.fixture(scope="session")
def talos_paper():
    return load_robot("talos", sensors="paper")


@pytest.fixture(scope="session")
def talos_none():
    return load_robot("talos", sensors="none")


@pytest.fixture(scope="session")
def g1_paper():
    return load_robot("g1", sensors="paper")
