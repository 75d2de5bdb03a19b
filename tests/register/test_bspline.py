"""The B-spline refinement's ITK thread count (register.bspline.set_threads)."""

from __future__ import annotations

import pytest

from phenofuse.register.bspline import set_threads

itk = pytest.importorskip("itk")


@pytest.fixture
def restore_threads():
    before = itk.MultiThreaderBase.GetGlobalDefaultNumberOfThreads()
    yield
    itk.MultiThreaderBase.SetGlobalDefaultNumberOfThreads(before)


def test_the_process_limit_caps_the_configured_threads(monkeypatch, restore_threads):
    """A pipeline worker limited to 1 thread (executors.limit_threads sets the variable)
    keeps 1 whatever [registration.bspline] threads says; without a limit the setting holds."""
    monkeypatch.setenv("ITK_GLOBAL_DEFAULT_NUMBER_OF_THREADS", "1")
    set_threads(4)
    assert itk.MultiThreaderBase.GetGlobalDefaultNumberOfThreads() == 1
    monkeypatch.delenv("ITK_GLOBAL_DEFAULT_NUMBER_OF_THREADS")
    set_threads(2)
    assert itk.MultiThreaderBase.GetGlobalDefaultNumberOfThreads() == 2
