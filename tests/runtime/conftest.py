"""Shared helpers of the runtime tests."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def run_strokes():
    """A function that arms the soft-PLC's auto cycle, starts the loop and runs it to ``n`` strokes.

    ``run(sim, loop, n=1, max_cycles=100_000)`` stops early at the first fault or after ``max_cycles``
    cycles, then stops the loop; the caller asserts what it expects of ``loop.stats``.
    """

    def run(sim, loop, n: int = 1, max_cycles: int = 100_000) -> None:
        sim.set_inputs(cycle_start=False)
        loop.start()
        for _ in range(5):
            loop.tick()
        sim.set_inputs(cycle_start=True)  # a start is a rising edge
        while loop.stats.strokes < n and not loop.stats.faults and loop.stats.cycles < max_cycles:
            loop.tick()
        loop.stop()

    return run
