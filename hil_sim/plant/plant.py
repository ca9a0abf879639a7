"""The press plant: P plants with their own parameters, stepped together on a fixed step."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fbpress.hil_sim.plant.backends import NumbaBackend, PythonBackend, numba_available
from fbpress.hil_sim.plant.config import PlantConfig, oscillator_limits
from fbpress.hil_sim.plant.equations import INPUT_NAMES, K, S
from fbpress.hil_sim.plant.params import parameter_vector, rest_state
from fbpress.hil_sim.plant.sensor import Btl7


@dataclass
class PlantInputs:
    """Actuator commands for P plants, all ``(P,)`` arrays, held constant over one :meth:`Plant.step`."""

    pump_rpm_cmd: np.ndarray  #: float: servo pump P1 speed command, rpm; + lifts the slide (fills the fast cylinder)
    valve_mA: np.ndarray  #: float: YB1 current, 0..40 mA
    prefill_open: np.ndarray  #: bool: prefill (charging) valve open (FA, DT, FR, idle); closed in BL
    decompress_open: np.ndarray  #: bool: main-cylinder decompression (at BL end)
    eject_enable: np.ndarray  #: bool: FR: the ejection pulse fires when the slide passes x_ej going down
    #: float: the V-ring/counter pressure valves' setpoint, a fraction 0..1 of the part's forces (1 = the tool
    #: works; the PLC releases them at BL's end and, in a stop under load, lowers them with the force they hold)
    forces_cmd: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.forces_cmd is None:
            self.forces_cmd = np.ones(np.shape(self.pump_rpm_cmd))

    @classmethod
    def zeros(cls, P: int) -> PlantInputs:
        """Prefill open, pump stopped, valve closed, no decompression, no ejection, the V-ring/counter forces on."""
        return cls(
            pump_rpm_cmd=np.zeros(P),
            valve_mA=np.zeros(P),
            prefill_open=np.ones(P, dtype=bool),
            decompress_open=np.zeros(P, dtype=bool),
            eject_enable=np.zeros(P, dtype=bool),
            forces_cmd=np.ones(P),
        )

    def row(self) -> list[float]:
        """The inputs of a single plant as floats (:data:`INPUT_NAMES` order); checks shape and finiteness.

        The P = 1 fast path of :meth:`matrix` (no numpy temporaries: it runs every PLC scan).
        """
        out = []
        for name in INPUT_NAMES:
            a = getattr(self, name)
            if getattr(a, "shape", None) != (1,):
                raise ValueError(
                    f"PlantInputs.{name}: expected shape (1,), got {getattr(a, 'shape', type(a).__name__)}"
                )
            f = float(a[0])
            if not math.isfinite(f):
                raise ValueError(f"PlantInputs.{name}[0]: not finite ({f})")
            out.append(f)
        return out

    def matrix(self, P: int, out: np.ndarray | None = None) -> np.ndarray:
        """The inputs as a ``(P, 6)`` float array (:data:`INPUT_NAMES` columns); checks shape and finiteness."""
        m = np.empty((P, len(INPUT_NAMES))) if out is None else out
        for j, name in enumerate(INPUT_NAMES):
            a = getattr(self, name)
            if np.shape(a) != (P,):
                raise ValueError(f"PlantInputs.{name}: expected shape ({P},), got {np.shape(a)}")
            m[:, j] = a
        if not np.isfinite(m).all():
            i, j = (int(k[0]) for k in np.nonzero(~np.isfinite(m)))
            raise ValueError(f"PlantInputs.{INPUT_NAMES[j]}[{i}]: not finite ({m[i, j]})")
        return m


def _ro(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


class Plant:
    """P press plants, each with its own :class:`PlantConfig`, integrated together on a fixed step.

    Parameters
    ----------
    configs
        One config (P = 1) or one per plant.
    dt
        Integration substep, s (100 µs gives event times within 1 ms of a 10 µs reference).
    seed
        Seed of the sensor noise; plant ``i`` uses the stream ``[seed, i]``.
    backend
        ``"python"`` (interpreted; the default for P = 1, real-time capable) or ``"numba"``
        (compiled; the default for P > 1 when numba is installed).

    Notes
    -----
    All quantities are SI and ``(P,)`` arrays; pressures gauge.  The state is at rest after
    construction (see :meth:`reset`).
    """

    def __init__(
        self,
        configs: PlantConfig | Sequence[PlantConfig],
        dt: float = 1e-4,
        seed: int = 0,
        *,
        backend: str | None = None,
    ) -> None:
        cfgs = [configs] if isinstance(configs, PlantConfig) else list(configs)
        if not cfgs:
            raise ValueError("Plant needs at least one PlantConfig")
        if not all(isinstance(c, PlantConfig) for c in cfgs):
            raise TypeError("Plant configs must be PlantConfig instances (see load_plant_config)")
        if not (isinstance(dt, float | int) and math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        self.configs: list[PlantConfig] = cfgs
        self.P: int = len(cfgs)
        self.dt: float = float(dt)
        self.seed = int(seed)
        self._check_step(cfgs, self.dt)
        if backend is None:
            backend = "numba" if self.P > 1 and numba_available() else "python"
        params = [parameter_vector(c) for c in cfgs]
        if backend == "python":
            self._be: PythonBackend | NumbaBackend = PythonBackend(params)
        elif backend == "numba":
            self._be = NumbaBackend(params)
        else:
            raise ValueError(f"backend must be 'python' or 'numba', got {backend!r}")
        self.backend: str = backend
        self._u_buf = np.empty((self.P, len(INPUT_NAMES)))
        self._sensor = Btl7([c.sensor for c in cfgs], self.seed)
        self.reset()

    @staticmethod
    def _check_step(cfgs: Sequence[PlantConfig], dt: float) -> None:
        for i, c in enumerate(cfgs):
            limits = oscillator_limits(c)
            limits["slide friction (F_C/ε)"] = c.slide.coulomb_friction_N / (
                c.slide.friction_smoothing_m_s * c.slide.mass_kg
            )
            for what, w in limits.items():
                if w * dt > 1.0:
                    raise ValueError(
                        f"plant {i}: dt = {dt:g} s is too large for the {what} (ω·dt = {w * dt:.2f} > 1); "
                        f"use dt ≤ {1.0 / w:.2g} s"
                    )

    # ---------------------------------------------------------------- stepping
    def reset(self) -> None:
        """Slide at rest on the BDC stop, pressures at rest, accumulators charged, source at stage 1.

        The sensor's noise streams restart and its delay line is primed, so a run after
        ``reset()`` repeats exactly for the same seed.
        """
        self._be.load([rest_state(c) for c in self.configs])
        self._k = 0  # substeps since reset
        self._j = 1  # next sensor sample
        self._next_sample_k = self._sample_step(1)
        self._sensor.reset(self._be.column(S["x"]))

    def _sample_step(self, j: int) -> int:
        return math.ceil(j * self._sensor.period_s / self.dt - 1e-9)

    def step(self, u: PlantInputs, n: int = 1) -> None:
        """Advance every plant by ``n`` substeps of ``dt`` with the inputs ``u`` held.

        Raises
        ------
        ValueError
            If an input array has the wrong shape or a non-finite value (nothing is stepped).
        """
        if n < 0:
            raise ValueError(f"n must be >= 0, got {n}")
        if self.backend == "python":
            inputs = [u.row()] if self.P == 1 else u.matrix(self.P).tolist()
        else:
            inputs = u.matrix(self.P, self._u_buf)
        while n > 0:
            chunk = min(n, self._next_sample_k - self._k)
            if chunk > 0:
                self._be.advance(inputs, chunk, self.dt)
                self._k += chunk
                n -= chunk
            while self._k >= self._next_sample_k:
                self._sensor.capture(self._be.column(S["x"]))
                self._j += 1
                self._next_sample_k = self._sample_step(self._j)

    def sensor_position_m(self) -> np.ndarray:
        """What the BTL7 reports at time :attr:`t`, m (read-only ``(P,)``)."""
        return self._sensor.reading()

    def set_slug_thickness_m(self, thickness_m: float | Sequence[float] | np.ndarray) -> None:
        """Put a slug of this thickness on the die (0 removes it); one value or one per plant."""
        th = np.broadcast_to(np.asarray(thickness_m, dtype=float), (self.P,))
        for i, (t, c) in enumerate(zip(th, self.configs, strict=True)):
            if not (math.isfinite(t) and 0.0 <= t < c.tool.touch_position_m):
                raise ValueError(
                    f"slug_thickness_m[{i}] = {t}: must be >= 0 and below "
                    f"tool.touch_position_m ({c.tool.touch_position_m})"
                )
        self._be.set_param(K["slug_t"], th)

    # ---------------------------------------------------------------- readings
    def snapshot(self) -> np.ndarray:
        """All state variables of all plants, ``(P, len(STATE_NAMES))`` copy (one call, for tracing)."""
        return np.array(self._be.states, dtype=float)

    def state(self, name: str) -> np.ndarray:
        """Any state variable by its :data:`~fbpress.hil_sim.plant.equations.STATE_NAMES` name (copy, ``(P,)``)."""
        return _ro(self._be.column(S[name]))

    @property
    def t(self) -> float:
        """Simulated time since reset, s (the same for every plant)."""
        return self._k * self.dt

    @property
    def x(self) -> np.ndarray:
        """True slide position, up from BDC, m."""
        return self.state("x")

    @property
    def v(self) -> np.ndarray:
        """True slide speed, m/s (+ up)."""
        return self.state("v")

    @property
    def p_m(self) -> np.ndarray:
        """Main cylinder pressure, Pa."""
        return self.state("p_m")

    @property
    def p_f(self) -> np.ndarray:
        """Fast cylinder pressure, Pa."""
        return self.state("p_f")

    @property
    def p_s(self) -> np.ndarray:
        """YB1 inlet (accumulator source) pressure, Pa."""
        return self.state("p_s")

    @property
    def source_stage(self) -> np.ndarray:
        """Selected accumulator stage, 1..5 (int)."""
        return _ro(self._be.column(S["stage"]).astype(int))

    @property
    def source_switches(self) -> np.ndarray:
        """Source stage switches since reset (int)."""
        return _ro(self._be.column(S["switches"]).astype(int))

    @property
    def force_process_N(self) -> np.ndarray:  # noqa: N802 - unit suffix
        """Process force (V-ring + counter + blanking) on the slide, N (acts downward)."""
        return self.state("F_p")

    @property
    def slug_force_N(self) -> np.ndarray:  # noqa: N802 - unit suffix
        """Force of the slug on the slide, N (0 without slug contact)."""
        return self.state("F_slug")

    @property
    def frame_stretch_m(self) -> np.ndarray:
        """Crown (frame) stretch, m."""
        return self.state("xc")

    @property
    def pump_rpm(self) -> np.ndarray:
        """Actual servo pump speed, rpm."""
        return self.state("n")

    @property
    def plastic_penetration_m(self) -> np.ndarray:
        """Plastic penetration of the punch into the part, m (0 between strokes)."""
        return self.state("s_p")

    @property
    def valve_flow_m3_s(self) -> np.ndarray:
        """YB1 flow into the main cylinder, m³/s."""
        return self.state("q_v")
