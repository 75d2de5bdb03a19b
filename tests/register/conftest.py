"""Shared synthetic capture for the registration tests (rendered once per session)."""

from __future__ import annotations

import pytest

from phenofuse.register.synthetic import synthetic_capture


@pytest.fixture(scope="session")
def capture():
    """Half-size synthetic capture (640 x 512 master): 3 mono slaves + thermal, seed 0."""
    return synthetic_capture(scale=0.5, seed=0, slaves=["ms490", "ms680", "ms900", "thermal"])
