"""Settings shared by the whole suite."""

from __future__ import annotations

from collections.abc import Iterator

import pytest


@pytest.fixture(autouse=True, scope="session")
def _solvers_in_memory() -> Iterator[None]:
    """Build solvers in memory: compiling one per problem structure would cost the suite
    minutes. tests/test_solver_cache.py switches compiling on where it tests it."""
    mp = pytest.MonkeyPatch()
    mp.setenv("QFP_SOLVER_CACHE", "off")
    yield
    mp.undo()
