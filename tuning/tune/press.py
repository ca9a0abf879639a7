"""P copies of the press, as the runtime sees them through the soft-PLC, stepped together (GA tuning).

One :class:`PressPopulation` is the lockstep bench (:class:`fbpress.hil_sim.lockstep.LockstepSim`) for
a population: the plant equations compiled for ``(P, ·)`` states
(:class:`fbpress.hil_sim.plant.backends.NumbaBackend`, the backend ``Plant([cfg] * P)`` uses), the BTL7
sensor, and the PLC's output logic (:class:`fbpress.tuning.tune.plc.PopulationPlc`), with the same
ordering as the lockstep driver: the plant integrates one scan period with the outputs of the
last scan, then the PLC scans — reads the latest command, sets the outputs, publishes the
sensor reading and the pressures as REALs.

Two things differ from ``Plant`` on purpose:

* **Common sensor noise.**  Every press of the population gets the *same* noise sample at a
  sensor instant: the stream ``numpy.random.default_rng([noise_seed, 0])`` that ``Plant``
  gives its plant 0.  Candidates are then compared on one noise realisation (common random
  numbers), a candidate's result does not depend on its place in the population or on how the
  population is split over processes, and P = 1 reproduces ``Plant`` exactly.
* **Snapshots.**  :meth:`snapshot` captures one press (plant state, sensor delay line, noise
  position, PLC state, time) and :meth:`load` puts every press of a population in it: each
  stage is tuned from a realistic entry state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fbpress.hil_sim.lockstep import plant_pump_limit_rpm
from fbpress.hil_sim.plant import Plant, PlantConfig
from fbpress.hil_sim.plant.backends import NumbaBackend
from fbpress.hil_sim.plant.equations import INPUT_NAMES, S
from fbpress.hil_sim.plant.params import parameter_vector, rest_state
from fbpress.hil_sim.plant.sensor import btl7_reading
from fbpress.hil_sim.plc import PlcConfig
from fbpress.runtime.plc.layout import RING_SLOTS
from fbpress.tuning.tune.plc import PopulationPlc

__all__ = ["PressPopulation", "PressSnapshot"]

_MM = 1e-3
_BAR = 1e5
_NOISE_BLOCK = 1 << 15


def _ratio(a: float, b: float, what: str) -> int:
    r = a / b
    n = round(r)
    if n < 1 or abs(r - n) > 1e-9 * max(1.0, r):
        raise ValueError(f"{what}: {a:g} s must be a whole multiple of {b:g} s")
    return n


@dataclass(frozen=True)
class PressSnapshot:
    """One press at one instant: enough for :meth:`PressPopulation.load` to continue from it."""

    t: float
    scans: int
    plant_state: tuple[float, ...]
    sensor_ring: tuple[float, ...]
    sensor_head: int
    noise_index: int
    plc: dict
    plc_ring: tuple[float, ...] = ()
    """The PLC's position ring (layout 2), element ``h MOD RING_SLOTS`` the sample of scan ``h``."""


class PressPopulation:
    """P presses (plant + BTL7 + PLC output logic) stepped together, one PLC scan at a time.

    Parameters
    ----------
    plant_config : PlantConfig
        The same plant for every press.
    P : int
        Population size.
    dt : float
        Plant substep [s] (checked like :class:`fbpress.hil_sim.plant.Plant` does).
    plc_config : fbpress.hil_sim.plc.PlcConfig, optional
        The emulated PLC (scan period, decompression, limits).
    noise_seed : int
        Seed of the one sensor noise stream all presses share.

    Attributes
    ----------
    t : float
        Plant time of the last scan [s].
    scans : int
        PLC scans so far (the PLC heartbeat).
    """

    def __init__(
        self,
        plant_config: PlantConfig,
        P: int,
        *,
        dt: float = 1e-4,
        plc_config: PlcConfig | None = None,
        noise_seed: int = 0,
    ) -> None:
        if P < 1:
            raise ValueError(f"population size must be >= 1, got {P}")
        Plant(plant_config, dt=dt, backend="python")  # validates dt against the plant's fastest modes
        self.config = plant_config
        self.P = int(P)
        self.dt = float(dt)
        self.plc = PopulationPlc(self.P, plc_config, pump_max_rpm=plant_pump_limit_rpm(plant_config))
        sc = plant_config.sensor
        self.scan_period_s = self.plc.config.scan_period_s
        self._sample_steps = _ratio(sc.sample_period_s, self.dt, "sensor.sample_period_s")
        self._samples_per_scan = _ratio(self.scan_period_s, sc.sample_period_s, "plc.scan_period_s")
        self._amp, self._lam, self._res, self._sigma = (
            sc.nonlinearity_m,
            sc.nonlinearity_period_m,
            sc.resolution_m,
            sc.noise_std_m,
        )
        self._delay = sc.delay_samples
        self._depth = self._delay + 1
        self._noise_seed = int(noise_seed)
        self._noise = np.random.default_rng([self._noise_seed, 0]).standard_normal(_NOISE_BLOCK)
        self._be = NumbaBackend([parameter_vector(plant_config)] * self.P)
        self._u = np.zeros((self.P, len(INPUT_NAMES)))
        self._ix, self._iv = S["x"], S["v"]
        self._ipm, self._ipf, self._ips = S["p_m"], S["p_f"], S["p_s"]
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Every press at rest on BDC, time 0, then the PLC's first scan (idle command)."""
        self._be.load([rest_state(self.config)] * self.P)
        self.t = 0.0
        self.scans = 0
        self._noise_j = 0
        self._ring = np.empty((self._depth, self.P))
        self._head = 0
        self.plc_ring_m = np.zeros((RING_SLOTS, self.P))
        x = self._be.states[:, self._ix]
        for _ in range(self._depth):
            self._capture(x)
        self.plc = PopulationPlc(self.P, self.plc.config, pump_max_rpm=self.plc.pump_max_rpm)
        zeros = np.zeros(self.P)
        self._publish()
        self.plc.scan(0.0, np.zeros(self.P, dtype=np.int8), zeros, zeros, np.zeros(self.P, dtype=bool), self.p_m_true)

    def snapshot(self, i: int = 0) -> PressSnapshot:
        """Press ``i`` now."""
        ring = self._ring[:, i]
        return PressSnapshot(
            t=self.t,
            scans=self.scans,
            plant_state=tuple(float(v) for v in self._be.states[i]),
            sensor_ring=tuple(float(v) for v in ring),
            sensor_head=self._head,
            noise_index=self._noise_j,
            plc=self.plc.state(i),
            plc_ring=tuple(float(v) for v in self.plc_ring_m[:, i]),
        )

    def load(self, snap: PressSnapshot) -> None:
        """Every press in the state ``snap``."""
        self._be.load([snap.plant_state] * self.P)
        self.t = snap.t
        self.scans = snap.scans
        self._ring = np.repeat(np.asarray(snap.sensor_ring, dtype=float)[:, None], self.P, axis=1)
        self._head = snap.sensor_head
        self._noise_j = snap.noise_index
        self.plc.load(snap.plc)
        self.plc_ring_m = np.repeat(np.asarray(snap.plc_ring, dtype=float)[:, None], self.P, axis=1)
        self._publish()

    # ------------------------------------------------------------------ stepping
    def _noise_at(self, j: int) -> float:
        if j >= len(self._noise):
            # The stream is one sequence: drawing a longer prefix from the same seed extends it.
            n = max(2 * len(self._noise), j + 1)
            self._noise = np.random.default_rng([self._noise_seed, 0]).standard_normal(n)
        return float(self._noise[j])

    def _capture(self, x: np.ndarray) -> None:
        noise = self._sigma * self._noise_at(self._noise_j)
        self._noise_j += 1
        self._head = (self._head + 1) % self._depth
        self._ring[self._head] = btl7_reading(x, noise, self._amp, self._lam, self._res)

    def _publish(self) -> None:
        reading = self._ring[(self._head - self._delay) % self._depth]
        self.sensor_m = reading  # what the PLC's own logic reads (the tool-zone cap)
        st = self._be.states
        # What the runtime decodes: REALs in mm and bar, back to SI.
        self.position_m = (reading * 1e3).astype(np.float32).astype(np.float64) * _MM
        self.plc_ring_m[self.scans % RING_SLOTS] = self.position_m  # the PLC's ring, as the soft-PLC fills it
        self.p_m_true = st[:, self._ipm].copy()
        self.p_f_true = st[:, self._ipf].copy()
        self.main_pressure_Pa = (self.p_m_true / _BAR).astype(np.float32).astype(np.float64) * _BAR
        self.fast_pressure_Pa = (st[:, self._ipf] / _BAR).astype(np.float32).astype(np.float64) * _BAR
        self.supply_pressure_Pa = (st[:, self._ips] / _BAR).astype(np.float32).astype(np.float64) * _BAR

    def scan(
        self,
        ks: np.ndarray,
        pump_rpm: np.ndarray,
        valve_mA: np.ndarray,
        active: np.ndarray,
        preview: tuple[np.ndarray, ...] | None = None,
    ) -> None:
        """Advance one scan period with the held outputs, then scan with this command block.

        Parameters
        ----------
        ks : numpy.ndarray
            ``(P,)`` int8 stage codes of the command (:func:`fbpress.tuning.tune.plc.ks_code`).
        pump_rpm, valve_mA : numpy.ndarray
            ``(P,)`` commands [rpm, mA].
        active : numpy.ndarray
            ``(P,)`` bool ``controller_active``.
        preview : tuple of numpy.ndarray, optional
            The command preview (see :meth:`fbpress.tuning.tune.plc.PopulationPlc.scan`).
        """
        plc, u, be = self.plc, self._u, self._be
        for i, name in enumerate(INPUT_NAMES):  # the PLC's outputs are named as the plant's inputs
            u[:, i] = getattr(plc, name)
        for _ in range(self._samples_per_scan):
            be.advance(u, self._sample_steps, self.dt)
            self._capture(be.states[:, self._ix])
        self.scans += 1
        self.t = self.scans * self.scan_period_s
        self._publish()
        plc.scan(
            self.t, ks, pump_rpm, valve_mA, active, self.p_m_true, self.sensor_m, preview, self.scans,
            self.p_f_true,
        )

    # ------------------------------------------------------------------ truth
    @property
    def x(self) -> np.ndarray:
        """True slide positions [m] (copy)."""
        return self._be.states[:, self._ix].copy()

    @property
    def v(self) -> np.ndarray:
        """True slide speeds [m/s] (copy)."""
        return self._be.states[:, self._iv].copy()

    def finite(self) -> np.ndarray:
        """``(P,)`` bool: the press's state is finite (a diverged plant is not)."""
        return np.isfinite(self._be.states).all(axis=1)


def steps_per_cycle(population: PressPopulation, rate_hz: float) -> int:
    """PLC scans per control cycle at ``rate_hz`` (the loop period must be whole scans)."""
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"loop.rate_hz must be > 0, got {rate_hz}")
    return _ratio(1.0 / rate_hz, population.scan_period_s, "loop period (1/loop.rate_hz)")
