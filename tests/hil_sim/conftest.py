"""Fixtures for the soft-PLC tests: a tiny fake plant (protocol and PLC-logic tests need no physics)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest


class FakePlant:
    """A P = 1 stand-in for :class:`fbpress.hil_sim.plant.Plant` with the same read-only attributes.

    The slide speed is proportional to the commands it receives (so a test can see
    whether the PLC passed a command through); pressures, slug force and source stage
    are plain attributes a test sets.  It records the last inputs it was stepped with.
    """

    P = 1
    pump_max_rpm = 2500.0

    def __init__(self, dt: float = 1e-4) -> None:
        self.dt = dt
        self.reset()

    def zero_inputs(self) -> SimpleNamespace:
        return SimpleNamespace(
            pump_rpm_cmd=np.zeros(1),
            valve_mA=np.zeros(1),
            prefill_open=np.ones(1, dtype=bool),
            decompress_open=np.zeros(1, dtype=bool),
            eject_enable=np.zeros(1, dtype=bool),
            forces_cmd=np.ones(1),
        )

    def reset(self) -> None:
        self.t = 0.0
        self.x = np.zeros(1)
        self.v = np.zeros(1)
        self.p_m = np.zeros(1)
        self.p_f = np.zeros(1)
        self.p_s = np.full(1, 35e5)
        self.source_stage = np.ones(1, dtype=int)
        self.slug_force_N = np.zeros(1)
        self.slug_thickness_m = 0.0
        self.steps = 0
        self.last_inputs: dict[str, float] = {}

    def step(self, u, n: int = 1) -> None:
        # 1000 rpm -> 10 mm/s; 10 mA -> 1 mm/s: enough to tell "passed through" from "forced to 0".
        self.v[0] = float(u.pump_rpm_cmd[0]) * 1e-5 + float(u.valve_mA[0]) * 1e-4
        self.x[0] += self.v[0] * n * self.dt
        self.t += n * self.dt
        self.steps += n
        self.last_inputs = {
            "pump_rpm_cmd": float(u.pump_rpm_cmd[0]),
            "valve_mA": float(u.valve_mA[0]),
            "prefill_open": bool(u.prefill_open[0]),
            "decompress_open": bool(u.decompress_open[0]),
            "eject_enable": bool(u.eject_enable[0]),
            "forces_cmd": float(u.forces_cmd[0]),
        }

    def sensor_position_m(self) -> np.ndarray:
        return self.x.copy()

    def set_slug_thickness_m(self, thickness_m: float) -> None:
        self.slug_thickness_m = thickness_m


@pytest.fixture
def fake_plant_class() -> type[FakePlant]:
    return FakePlant


@pytest.fixture
def fake_plant() -> FakePlant:
    return FakePlant()


@pytest.fixture
def fake_sim(fake_plant):
    """A LockstepSim around the fake plant (no physics, exact PLC behaviour)."""
    from fbpress.hil_sim.lockstep import LockstepSim

    return LockstepSim(plant=fake_plant)
