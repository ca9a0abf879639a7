"""Lockstep simulation: plant + soft-PLC on a simulated clock, no sockets.

:class:`LockstepSim` gives the runtime a :class:`fbpress.runtime.plc.link.Link` on the PLC's DB byte
arrays and a :class:`fbpress.runtime.clock.Clock` whose ``sleep_until`` advances the plant (100 µs
substeps, a PLC scan at every 1 ms boundary), so the very same loop runs deterministically and as
fast as the plant computes.  A read sees the last scan's data and a write acts at the next scan, as
on the real PLC; a request takes the time the S7 timing model (:mod:`fbpress.hil_sim.s7timing`,
``ideal`` by default: none) gives it on the simulated clock; transport faults act on the link.
Usage and ordering: docs/soft-plc.md ("Lockstep").
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import structlog
from pydantic import BaseModel

from fbpress.hil_sim.plc import PlcConfig, SlideBalance, SoftPlc
from fbpress.hil_sim.s7timing import IdealModel, S7TimingModel, model_for
from fbpress.hil_sim.scenarios import ScenarioEngine, ScenarioError, as_specs, part_files
from fbpress.runtime.plc.layout import PC_TO_PLC, PcToPlc, PlcToPc
from fbpress.runtime.plc.link import LinkDownError, LinkProtocolError, LinkTimeoutError
from fbpress.runtime.plc.timing import S7Timing

log = structlog.get_logger("fbpress.sim.lockstep")


def plant_pump_limit_rpm(config: Any) -> float | None:
    """The pump speed limit (rpm) from a plant config, or None if it cannot be found there."""
    pump = getattr(config, "pump", None)
    for name in ("max_speed_rpm", "max_rpm"):
        value = getattr(pump, name, None) if pump is not None else None
        if value is not None:
            return float(value)
    return None


def plant_slide_balance(config: Any) -> SlideBalance | None:
    """The machine constants of the PLC's stop under load (areas, slide weight) from a plant config, or None."""
    try:
        return SlideBalance(
            main_area_m2=float(config.main_cylinder.area_m2),
            fast_area_m2=float(config.fast_cylinder.area_m2),
            weight_N=float(config.slide.mass_kg * config.slide.gravity_m_s2),
        )
    except AttributeError:
        return None


def build_plant(
    plant_config: Any = None,
    parts: Iterable[Path] = (),
    *,
    dt: float = 1e-4,
    seed: int = 0,
) -> tuple[Any, Any]:
    """Make a P = 1 plant from a config, a config file path or None (defaults), plus part files.

    Returns
    -------
    plant, config
    """
    from fbpress.hil_sim.plant import Plant, load_plant_config

    parts = list(parts)
    if plant_config is None or isinstance(plant_config, str | Path):
        config = load_plant_config(plant_config, overrides=parts)
    else:
        if parts:
            raise ScenarioError("scenario 'part' needs the plant config as a file path (or None), not a PlantConfig")
        config = plant_config
    return Plant(config, dt=dt, seed=seed), config


def make_plant_inputs(plant: Any) -> Any:
    """Zero (rest) inputs for ``plant``; a test double may provide its own ``zero_inputs()``."""
    factory = getattr(plant, "zero_inputs", None)
    if factory is not None:
        return factory()
    from fbpress.hil_sim.plant import PlantInputs

    return PlantInputs.zeros(plant.P)


class _PlantSlug:
    """Scenario target for plant faults."""

    def __init__(self, plant: Any) -> None:
        self.plant = plant

    def set_slug_thickness_m(self, thickness_m: float) -> None:
        setter = getattr(self.plant, "set_slug_thickness_m", None)
        if setter is None:
            raise ScenarioError("scenario 'slug': this plant cannot place a slug at run time (no set_slug_thickness_m)")
        setter(thickness_m)


class PlantDriver:
    """Advance a plant in substeps with a PLC scan at every scan boundary (shared by lockstep and real time).

    The scan at ``k = 0`` runs at construction, so the PLC block is valid before the first read.
    """

    def __init__(self, plant: Any, plc: SoftPlc, dt: float, after_scan: Any = None) -> None:
        ratio = plc.config.scan_period_s / dt
        self.steps_per_scan = round(ratio)
        if self.steps_per_scan < 1 or abs(ratio - self.steps_per_scan) > 1e-9 * max(1.0, ratio):
            raise ValueError(f"plc.scan_period_s ({plc.config.scan_period_s}) must be a multiple of dt ({dt})")
        self.plant, self.plc, self.dt = plant, plc, dt
        # called as after_scan(t, plc) after every scan (the soft-PLC's continuous mode, hil_sim/autocycle.py)
        self.after_scan = after_scan
        self.u = make_plant_inputs(plant)
        self.k = 0
        self._next_scan = 0
        self._scan()

    @property
    def t(self) -> float:
        """Plant time, s (an integer number of substeps: no accumulated rounding)."""
        return self.k * self.dt

    def reset(self) -> None:
        self.plant.reset()
        self.plc.reset()
        self.k = 0
        self._next_scan = 0
        self._scan()

    def _scan(self) -> None:
        self.plc.scan(self.k * self.dt, self.plant).write_into(self.u)
        self._next_scan = self.k + self.steps_per_scan
        if self.after_scan is not None:
            self.after_scan(self.k * self.dt, self.plc)

    def advance_to_step(self, k_target: int) -> None:
        """Integrate up to substep ``k_target``, scanning at each boundary reached."""
        plant, u = self.plant, self.u
        while self.k < k_target:
            n = min(k_target, self._next_scan) - self.k
            plant.step(u, n)
            self.k += n
            if self.k == self._next_scan:
                self._scan()

    def step_for(self, t: float) -> int:
        """The first substep index at or after time ``t``."""
        return max(0, math.ceil(t / self.dt - 1e-6))


class SimClock:
    """:class:`fbpress.runtime.clock.Clock` on simulated time: ``sleep_until`` advances the simulation."""

    def __init__(self, sim: LockstepSim) -> None:
        self._sim = sim

    def now(self) -> float:
        return self._sim.t

    def sleep_until(self, t: float) -> None:
        self._sim.run_until(t)


class LockstepLink:
    """:class:`fbpress.runtime.plc.link.Link` straight onto the soft-PLC's DB byte arrays.

    A request reaching the PLC at ``t`` is served (data read, or write applied) at the model's
    service instant and answered at its answer instant: the call advances the simulated clock to
    both.  An answer later than ``io_timeout_s`` costs ``io_timeout_s`` and raises
    :class:`~fbpress.runtime.plc.link.LinkTimeoutError` (the link closes, as the S7 link does); a
    write the PLC serves after that time-out still lands, when the simulation reaches it.

    Parameters
    ----------
    sim
        The owning simulation (time advances on timeouts and latency).
    io_timeout_s
        Bound on each call, s: a frozen PLC costs this much, so does an answer the model makes later.
    connect_timeout_s
        Simulated cost of a connect attempt to a frozen PLC.
    latency_s
        A fixed time added to every answer, s (0: none), on top of ``timing``.
    timing
        The S7 timing model (:mod:`fbpress.hil_sim.s7timing`; None: ``ideal``, answers at once).
    """

    def __init__(
        self,
        sim: LockstepSim,
        *,
        io_timeout_s: float = 0.02,
        connect_timeout_s: float = 1.0,
        latency_s: float = 0.0,
        timing: S7TimingModel | None = None,
    ) -> None:
        self._sim = sim
        self.io_timeout_s = io_timeout_s
        self.connect_timeout_s = connect_timeout_s
        self.latency_s = latency_s
        self.timing = timing if timing is not None else IdealModel()
        self._instant = self.timing.ideal and not latency_s
        self._connected = False
        self._frozen = False
        self._down = False
        self.reads = 0
        self.writes = 0
        self.timeouts = 0

    # -- Link -------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._connected

    def connect(self) -> None:
        self._connected = False
        if self._down:
            raise LinkDownError("lockstep: connection refused (PLC restarting)")
        if self._frozen:
            # On a press the runtime connects from a helper thread (S7Link.connect_may_block) and keeps
            # cycling meanwhile; here the attempt fails at once, so the loop's simulated time is not
            # held for connect_timeout_s by a wait the real loop never makes.
            raise LinkDownError(f"lockstep: handshake not answered within {self.connect_timeout_s} s (PLC frozen)")
        self._connected = True

    def read_block(self) -> bytes:
        self._check()
        sim, plc = self._sim, self._sim.plc
        if self._instant:
            with plc.lock_plc_to_pc:
                data = bytes(plc.plc_to_pc)
            self.reads += 1
            return data
        t = sim.t
        served = self.timing.serve("read", t)
        t_answer = served.t_answer + self.latency_s
        if t_answer - t > self.io_timeout_s:
            self._time_out(t, "read")
        sim.run_to_service(served.t_service)
        with plc.lock_plc_to_pc:
            data = bytes(plc.plc_to_pc)
        sim.run_until(t_answer)
        self.reads += 1
        return data

    def write_block(self, data: bytes | bytearray) -> None:
        if len(data) != PC_TO_PLC.size:
            raise LinkProtocolError(f"lockstep: pc_to_plc is {PC_TO_PLC.size} bytes, write of {len(data)} refused")
        self._check()
        sim, plc = self._sim, self._sim.plc
        if self._instant:
            with plc.lock_pc_to_plc:
                plc.pc_to_plc[:] = data
            self.writes += 1
            return
        t = sim.t
        served = self.timing.serve("write", t)
        t_answer = served.t_answer + self.latency_s
        if t_answer - t > self.io_timeout_s:
            sim.pending_write(served.t_service, bytes(data))  # the PLC still serves it, after the client gave up
            self._time_out(t, "write")
        sim.run_to_service(served.t_service)
        with plc.lock_pc_to_plc:
            plc.pc_to_plc[:] = data
        sim.run_until(t_answer)
        self.writes += 1

    def close(self) -> None:
        self._connected = False

    def _time_out(self, t: float, what: str) -> None:
        self._sim.run_until(t + self.io_timeout_s)
        self._connected = False  # like the S7 link: after a timeout the stream is out of step
        self.timeouts += 1
        raise LinkTimeoutError(f"lockstep: {what} not answered within {self.io_timeout_s} s (S7 timing)")

    def _check(self) -> None:
        if not self._connected:
            raise LinkDownError("lockstep: not connected (dropped by the PLC or never connected)")
        if self._frozen:
            self._sim.advance(self.io_timeout_s)
            self._connected = False  # like the S7 link: after a timeout the stream is out of step
            raise LinkTimeoutError(f"lockstep: PLC did not answer within {self.io_timeout_s} s (frozen)")

    # -- scenario TransportTarget -------------------------------------------------
    def drop_clients(self) -> None:
        self._connected = False

    def freeze(self) -> None:
        self._frozen = True

    def thaw(self) -> None:
        self._frozen = False

    def go_down(self) -> None:
        self._down = True
        self._connected = False

    def come_back(self) -> None:
        self._down = False


class LockstepSim:
    """Plant + soft-PLC in lockstep on simulated time.

    Parameters
    ----------
    plant_config
        A ``PlantConfig``, a plant TOML path, or None for the built-in defaults.
    scenario
        Scenario spec(s): a ``--scenario`` string, a spec object, or a list
        (see :mod:`fbpress.hil_sim.scenarios`); ``part`` specs are merged into the plant
        config.
    seed
        Seed of the plant's sensor noise and the scenario noise.
    dt
        Plant substep, s (the PLC scans every ``plc_config.scan_period_s``).
    plc_config
        :class:`fbpress.hil_sim.plc.PlcConfig` (defaults: layout DB numbers, 100 ms
        watchdog, auto_mode and cycle_start on).
    plant
        Use this plant object instead of building one (test doubles).
    io_timeout_s, connect_timeout_s, latency_s
        See :class:`LockstepLink`.
    s7_timing
        How the PLC answers S7 requests: a preset name (``ideal``, ``s7-1200``, ``s7-1500``), a
        timing file (``FILE`` or ``FILE:NAME``), a :data:`fbpress.runtime.plc.timing.S7Timing`, a
        model, or None (``ideal``: at once).  Its random parts are seeded by ``seed``.
    auto_cycle
        Continuous mode (:class:`fbpress.hil_sim.autocycle.AutoCycle`), as ``fbpress sim serve --auto-cycle``.

    Attributes
    ----------
    plant, plc, link, clock, scenarios
    s7_timing_label : str
        The timing's name for reports.
    """

    def __init__(
        self,
        plant_config: Any = None,
        *,
        scenario: str | BaseModel | Iterable[str | BaseModel] | None = None,
        seed: int = 0,
        dt: float = 1e-4,
        plc_config: PlcConfig | None = None,
        plant: Any = None,
        io_timeout_s: float = 0.02,
        connect_timeout_s: float = 1.0,
        latency_s: float = 0.0,
        s7_timing: str | S7Timing | S7TimingModel | None = None,
        auto_cycle: Any = None,
    ) -> None:
        specs = as_specs(scenario)
        self.s7_timing_label, timing = model_for(s7_timing, seed=seed)
        if plant is None:
            plant, plant_config = build_plant(plant_config, part_files(specs), dt=dt, seed=seed)
        elif part_files(specs):
            raise ScenarioError("scenario 'part' cannot be applied to a plant object given directly")
        self.plant = plant
        self.plant_config = plant_config
        self.scenarios = ScenarioEngine(specs, seed=seed)
        self.auto_cycle = auto_cycle
        self.plc = SoftPlc(
            plc_config,
            pump_max_rpm=plant_pump_limit_rpm(plant_config) or getattr(plant, "pump_max_rpm", None),
            scenarios=self.scenarios,
            slide=plant_slide_balance(plant_config),
        )
        self.link = LockstepLink(
            self, io_timeout_s=io_timeout_s, connect_timeout_s=connect_timeout_s, latency_s=latency_s, timing=timing
        )
        self._pending: list[tuple[float, bytes]] = []
        self.clock = SimClock(self)
        self.scenarios.transport = self.link
        self.scenarios.plant = _PlantSlug(plant)
        self._driver = PlantDriver(plant, self.plc, plant.dt, auto_cycle.after_scan if auto_cycle else None)

    @property
    def t(self) -> float:
        """Simulated time, s."""
        return self._driver.t

    @property
    def dt(self) -> float:
        return self._driver.dt

    def run_until(self, t: float) -> None:
        """Advance the simulation to time ``t`` (no-op if already there)."""
        drv = self._driver
        while self._pending and self._pending[0][0] <= t:
            t_service, data = self._pending.pop(0)
            self.run_to_service(t_service)
            with self.plc.lock_pc_to_plc:
                self.plc.pc_to_plc[:] = data
        drv.advance_to_step(drv.step_for(t))

    def run_to_service(self, t: float) -> None:
        """Advance to the last substep at or before ``t`` (where a request served at ``t`` meets the PLC).

        A read there sees the scans up to ``t``, never one after it; a write there is seen by the first
        scan after ``t`` (the plant moves in whole substeps, so the clock cannot stop at ``t`` itself).

        Parameters
        ----------
        t : float
            The service instant, s of simulated time (no-op if already past).
        """
        drv = self._driver
        drv.advance_to_step(max(drv.k, math.floor(t / drv.dt + 1e-6)))

    def pending_write(self, t_service: float, data: bytes) -> None:
        """Apply a ``pc_to_plc`` write when the simulation reaches ``t_service`` (a write served late).

        Parameters
        ----------
        t_service : float
            When the PLC serves it, s of simulated time.
        data : bytes
            The whole ``pc_to_plc`` block.
        """
        self._pending.append((t_service, data))
        self._pending.sort(key=lambda p: p[0])

    def advance(self, duration_s: float) -> None:
        """Advance the simulation by ``duration_s``."""
        self.run_until(self.t + duration_s)

    def step_scans(self, n: int = 1) -> None:
        """Advance by ``n`` PLC scan periods."""
        self._driver.advance_to_step(self._driver.k + n * self._driver.steps_per_scan)

    def reset(self) -> None:
        """Plant at rest on BDC, PLC cold-started, time 0 (scenario state is kept)."""
        self._driver.reset()

    # -- control handle (same API as the real-time sim) --------------------------
    def inject(self, name: str, **params: Any) -> None:
        """Fire a fault at the next scan (see :meth:`fbpress.hil_sim.scenarios.ScenarioEngine.inject`)."""
        self.scenarios.inject(name, **params)

    def clear(self, name: str | None = None) -> None:
        """End a fault (all with None) at the next scan."""
        self.scenarios.clear(name)

    def set_inputs(self, **values: bool) -> None:
        """Operator inputs: ``auto_mode``, ``cycle_start``, ``estop``, ``fault_reset``."""
        self.plc.set_inputs(**values)

    def pulse_reset(self, duration_s: float = 0.05) -> None:
        """Operator reset press (held for ``duration_s`` of simulated time)."""
        self.plc.pulse_reset(duration_s)

    # -- stepping without a runtime (tests, tuning) ------------------------------
    def command(self, cmd: PcToPlc | None = None, **fields: Any) -> PcToPlc:
        """Write a ``pc_to_plc`` block as the PC would; keyword fields update ``cmd`` (or a fresh one).

        Returns the command written (so a test can bump ``pc_heartbeat`` and write it again).
        """
        cmd = cmd if cmd is not None else PcToPlc()
        for k, v in fields.items():
            if not hasattr(cmd, k):
                raise AttributeError(f"pc_to_plc has no field {k!r}")
            setattr(cmd, k, v)
        self.plc.write_command(cmd)
        return cmd

    def report(self) -> PlcToPc:
        """The current ``plc_to_pc`` block, decoded."""
        return self.plc.read_report()

    def status(self) -> dict[str, Any]:
        """A snapshot for logs and tests: time, true slide state, PLC state, active faults."""
        p = self.plant
        return {
            "t_s": self.t,
            "x_m": float(p.x[0]),
            "v_m_s": float(p.v[0]),
            "plc_heartbeat": self.plc.heartbeat,
            "pc_alive": self.plc.pc_alive,
            "outputs_live": self.plc.outputs_live,
            "pc_watchdog_tripped": self.plc.watchdog_tripped,
            "fault_latched": self.plc.fault_latched,
            "slug_detected": self.plc.slug_detected,
            "faults": self.scenarios.active_names(),
        }
