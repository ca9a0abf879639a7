"""Real-time soft-PLC: the plant at 10 kHz against the wall clock, a PLC scan per ms, S7 on a port.

:class:`RealtimeSim` runs the lockstep simulation's plant driver paced by the wall clock (a runner
thread sleeps to each scan boundary and catches up on what is due), while
:class:`fbpress.hil_sim.s7server.SoftPlcServer` serves the PLC's DB byte arrays under the same
locks, answering at the instants of the S7 timing model (``ideal``: at once); transport faults act
on the server from a worker thread.  :class:`SoftPlcProcess` runs
``fbpress sim serve`` in a subprocess with the same control API over JSON lines.  Lag, drift and
the control channel: docs/soft-plc.md ("Real time").
"""

from __future__ import annotations

import gc
import json
import os
import queue
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import structlog
from pydantic import BaseModel

from fbpress.hil_sim.autocycle import AutoCycle
from fbpress.hil_sim.lockstep import PlantDriver, _PlantSlug, build_plant, plant_pump_limit_rpm, plant_slide_balance
from fbpress.hil_sim.plc import PlcConfig, SoftPlc
from fbpress.hil_sim.s7server import SoftPlcServer
from fbpress.hil_sim.s7timing import S7TimingModel, model_for
from fbpress.hil_sim.scenarios import ScenarioEngine, ScenarioError, as_specs, part_files
from fbpress.runtime.plc.timing import S7Timing

log = structlog.get_logger("fbpress.sim.realtime")

# Longest burst (plant time) integrated without giving the GIL to the S7 handler threads.
_MAX_BURST_S = 0.005
_LAG_WINDOW = 120_000  # lag samples kept for percentiles (2 min at one per scan)
_EPISODES = 65_536  # stalls of this process kept (start, end, lag): a soak's faults are judged against them


class _ServerTransport:
    """Scenario transport target on the S7 server; actions run in order on a worker thread."""

    def __init__(self, server: SoftPlcServer) -> None:
        self.server = server
        self.errors: list[str] = []
        self._q: queue.Queue[str | None] = queue.Queue()
        self._th = threading.Thread(target=self._work, name="sim-transport", daemon=True)
        self._th.start()

    def _work(self) -> None:
        while (action := self._q.get()) is not None:
            try:
                getattr(self.server, action)()
            except Exception as exc:  # a failed come_back (port taken) must be visible, not fatal
                self.errors.append(f"{action}: {exc}")
                log.error("transport_action_failed", action=action, error=str(exc))
            finally:
                self._q.task_done()

    def drain(self) -> None:
        """Wait until every queued action has run (tests)."""
        self._q.join()

    def close(self) -> None:
        self._q.put(None)
        self._th.join(timeout=5.0)

    def drop_clients(self) -> None:
        self._q.put("drop_clients")

    def freeze(self) -> None:
        self._q.put("freeze")

    def thaw(self) -> None:
        self._q.put("thaw")

    def go_down(self) -> None:
        self._q.put("go_down")

    def come_back(self) -> None:
        self._q.put("come_back")


class RealtimeSim:
    """Plant + soft-PLC in real time, served over S7.

    Parameters
    ----------
    plant_config
        ``PlantConfig``, plant TOML path, or None (defaults).
    host, port
        Where the S7 server binds (port 0: a free one; see :attr:`port` after :meth:`start`).
    scenario, seed, dt, plc_config, plant
        As for :class:`fbpress.hil_sim.lockstep.LockstepSim`.
    rack, slot
        The CPU's address (S7-1200: 0 / 1).
    s7_timing
        How the server answers READ VAR / WRITE VAR: a preset name, a timing file
        (``FILE`` / ``FILE:NAME``), a timing, a model, or None (``ideal``); seeded by ``seed``.

    Notes
    -----
    Use as a context manager, or call :meth:`start` / :meth:`stop`.  All control
    methods are thread-safe and take effect at the next PLC scan.
    """

    def __init__(
        self,
        plant_config: Any = None,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        scenario: str | BaseModel | Iterable[str | BaseModel] | None = None,
        seed: int = 0,
        dt: float = 1e-4,
        plc_config: PlcConfig | None = None,
        plant: Any = None,
        rack: int = 0,
        slot: int = 1,
        s7_timing: str | S7Timing | S7TimingModel | None = None,
        auto_cycle: AutoCycle | None = None,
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
        self.plc = SoftPlc(
            plc_config,
            pump_max_rpm=plant_pump_limit_rpm(plant_config) or getattr(plant, "pump_max_rpm", None),
            scenarios=self.scenarios,
            slide=plant_slide_balance(plant_config),
        )
        self.server = SoftPlcServer(host=host, rack=rack, slot=slot, timing=timing)
        self.server.register_db(self.plc.config.db_plc_to_pc, self.plc.plc_to_pc, self.plc.lock_plc_to_pc)
        self.server.register_db(self.plc.config.db_pc_to_plc, self.plc.pc_to_plc, self.plc.lock_pc_to_plc)
        self.host = host
        self.port = port
        self._transport: _ServerTransport | None = None
        self.scenarios.plant = _PlantSlug(plant)
        self.auto_cycle = auto_cycle
        # the plant at every scan of the last 30 s: what a fault case's stop is judged by (plant_response)
        self.tape = None
        if plant_config is not None:
            from fbpress.hil_sim.faults.response import PlantTape

            self.tape = PlantTape(
                plant, plant_config.main_cylinder.relief_pressure_Pa, plant_config.fast_cylinder.relief_pressure_Pa,
                keep_s=30.0, scan_s=self.plc.config.scan_period_s,
            )
        self._driver = PlantDriver(plant, self.plc, plant.dt, self._after_scan)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._state_lock = threading.Lock()
        self._t0 = 0.0
        self._wall_end: float | None = None
        # a preallocated ring, not a deque: status() takes percentiles with numpy in ~1 ms instead of sorting a
        # Python list for ~18 ms while holding the GIL the scan thread needs
        self._lags = np.zeros(_LAG_WINDOW)
        self._lag_i = 0
        self._lag_n = 0
        self.max_lag_s = 0.0
        self.lag_s = 0.0
        # every stall of this process (a wake more than two scans late), on time.monotonic(): when the plant
        # stopped, when it had caught up, how late it was — the time the PC talked to a press that stood still
        self._episodes = np.zeros((_EPISODES, 3))
        self._episode_n = 0
        self.wakes = 0
        self.bursts_split = 0
        self.error: BaseException | None = None

    def _after_scan(self, t: float, plc: SoftPlc) -> None:
        if self.tape is not None:
            self.tape.note(t, plc.outputs, plc.outputs_live)
        if self.auto_cycle is not None:
            self.auto_cycle.after_scan(t, plc)

    def plant_response(self, t0_s: float, t1_s: float | None = None) -> dict[str, Any] | None:
        """The plant's response from plant time ``t0_s`` to ``t1_s`` (default now), as
        :func:`fbpress.hil_sim.faults.response.plant_response`; None without a plant config."""
        if self.tape is None:
            return None
        from fbpress.hil_sim.faults.response import decompression_rate_bar_per_ms, plant_response

        r = plant_response(self.tape, t0_s, self._driver.t if t1_s is None else t1_s)
        if r is not None:
            r["stop_decompression_bar_per_ms"] = round(decompression_rate_bar_per_ms(self.plant_config), 3)
        return r

    # -- lifecycle --------------------------------------------------------------------
    def start(self) -> int:
        """Start serving and running; returns the bound port."""
        if self._thread is not None:
            raise RuntimeError("RealtimeSim already started")
        self.port = self.server.start(self.port)
        self._transport = _ServerTransport(self.server)
        self.scenarios.transport = self._transport
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="sim-realtime", daemon=True)
        self._thread.start()
        log.info("realtime_sim_started", host=self.host, port=self.port)
        return self.port

    def stop(self) -> dict[str, Any]:
        """Stop the runner and the server; returns the final :meth:`status`."""
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout=5.0)
        if self._transport is not None:
            self._transport.close()
        self.server.stop()
        final = self.status()
        final["lag_episodes"] = self.lag_episodes()
        self._thread = None
        log.info("realtime_sim_stopped", **{k: v for k, v in final.items() if not isinstance(v, dict | list)})
        return final

    def __enter__(self) -> RealtimeSim:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # -- runner -------------------------------------------------------------------------
    def _run(self) -> None:
        drv = self._driver
        dt, spp = drv.dt, drv.steps_per_scan
        scan_s = dt * spp
        max_burst = max(spp, round(_MAX_BURST_S / dt))
        clock = time.perf_counter
        to_mono = time.monotonic() - clock()  # the episodes on the clock other processes share
        self._t0 = t0 = clock() - drv.t
        try:
            while not self._stop.is_set():
                now = clock() - t0
                k_due = int(now / dt + 1e-9)
                if k_due > drv.k:
                    lag = now - drv.t
                    self.wakes += 1
                    self.lag_s = lag
                    i = self._lag_i
                    self._lags[i] = lag
                    self._lag_i = (i + 1) % _LAG_WINDOW
                    if self._lag_n < _LAG_WINDOW:
                        self._lag_n += 1
                    if lag > self.max_lag_s:
                        self.max_lag_s = lag
                    # Scans overdue by more than two: this process stalled (an S7-1200 does not), and
                    # the PC's writes could not land meanwhile; the PLC's PC watchdog must not count it.
                    self.plc.catching_up = stalled = lag > 2.0 * scan_s
                    t_stood = t0 + drv.t
                    while drv.k < k_due and not self._stop.is_set():
                        drv.advance_to_step(min(k_due, drv.k + max_burst))
                        if drv.k < k_due:
                            self.bursts_split += 1
                            time.sleep(0)  # let the S7 handlers in during a long catch-up
                    self.plc.catching_up = False
                    if stalled:
                        start, end, n = t_stood + to_mono, clock() + to_mono, self._episode_n
                        prev = self._episodes[(n - 1) % _EPISODES] if n else None
                        if prev is not None and start <= prev[1]:
                            # stopped again before it had caught up (or during the catch-up): one stall
                            prev[1], prev[2] = end, max(prev[2], lag)
                        else:
                            row = self._episodes[n % _EPISODES]
                            row[0], row[1], row[2] = start, end, lag
                            self._episode_n = n + 1
                # One wake per scan: sleep to the next scan boundary (time.sleep overshoots by
                # ~0.1 ms; the next wake integrates whatever is due by then).
                delay = ((drv.k // spp) + 1) * spp * dt - (clock() - t0)
                if delay > 0:
                    time.sleep(delay)
        except BaseException as exc:  # the runner dying must be visible in status(), not a silent stall
            self.error = exc
            log.exception("realtime_runner_failed")
        finally:
            self._wall_end = clock() - t0

    def lag_episodes(self) -> list[list[float]]:
        """This process's stalls: ``[start, end, lag]`` each, on ``time.monotonic()`` [s], oldest first.

        A stall is a wake more than two scans late (an S7-1200 never is): ``start``
        is when the plant stood still, ``end`` when it had caught up, ``lag`` how far
        behind the wall clock it was at most (a wake late again before the catch-up
        ended belongs to the same stall).  The last 65,536 are kept (``lag_episodes_total``
        in :meth:`status` counts all).
        """
        n = self._episode_n
        rows = self._episodes[:n] if n <= _EPISODES else np.roll(self._episodes, -(n % _EPISODES), axis=0)
        return [[round(float(a), 6), round(float(b), 6), round(float(c), 6)] for a, b, c in rows]

    # -- control handle -----------------------------------------------------------------
    def inject(self, name: str, **params: Any) -> None:
        self.scenarios.inject(name, **params)

    def clear(self, name: str | None = None) -> None:
        self.scenarios.clear(name)

    def set_inputs(self, **values: bool) -> None:
        self.plc.set_inputs(**values)

    def pulse_reset(self, duration_s: float = 0.05) -> None:
        self.plc.pulse_reset(duration_s)

    def wait_transport(self) -> None:
        """Block until the queued server actions (freeze, drop, restart halves) have run."""
        if self._transport is not None:
            self._transport.drain()

    def status(self) -> dict[str, Any]:
        """Clocks and lag, PLC state, true slide state, active faults, server counters."""
        drv = self._driver
        if self._thread is None:
            wall = 0.0
        elif self._wall_end is not None:
            wall = self._wall_end
        else:
            wall = time.perf_counter() - self._t0
        n = self._lag_n
        med, p99 = np.percentile(self._lags[:n], [50.0, 99.0], method="lower") if n else (0.0, 0.0)
        late = np.array(list(self.server.answer_lateness_s), dtype=float)  # list(): one atomic copy
        late_med, late_p99 = np.percentile(late, [50.0, 99.0]) if late.size else (None, None)
        p = self.plant
        return {
            "t_s": drv.t,
            "wall_s": wall,
            "drift_pct": 100.0 * (wall - drv.t) / wall if wall > 0 else 0.0,
            "lag_s": self.lag_s,
            "max_lag_s": self.max_lag_s,
            "lag_median_s": float(med),
            "lag_p99_s": float(p99),
            "lag_episodes_total": self._episode_n,
            "wakes": self.wakes,
            "bursts_split": self.bursts_split,
            "scans": self.plc.scans,
            "plc_heartbeat": self.plc.heartbeat,
            "x_m": float(p.x[0]),
            "v_m_s": float(p.v[0]),
            "pc_alive": self.plc.pc_alive,
            "outputs_live": self.plc.outputs_live,
            "pc_watchdog_tripped": self.plc.watchdog_tripped,
            "fault_latched": self.plc.fault_latched,
            "slug_detected": self.plc.slug_detected,
            "faults": self.scenarios.active_names(),
            "s7_timing": self.s7_timing_label,
            "answer_late_median_s": None if late_med is None else float(late_med),
            "answer_late_p99_s": None if late_p99 is None else float(late_p99),
            "server_running": self.server.running,
            "connections": self.server.connections,
            "server": dict(self.server.stats),
            "transport_errors": list(self._transport.errors) if self._transport else [],
            "runner_error": repr(self.error) if self.error else None,
            "auto_cycle": self.auto_cycle.status() if self.auto_cycle else None,
        }


class SoftPlcProcess:
    """``fbpress sim serve`` in a subprocess, controlled over JSON lines on its stdin/stdout.

    Same control methods as :class:`RealtimeSim` (``inject``, ``clear``,
    ``set_inputs``, ``pulse_reset``, ``status``); :meth:`stop` ends it and
    returns its final status.  Its log (stderr) goes to a temporary file, see
    :meth:`log_text`.
    """

    def __init__(self, proc: subprocess.Popen, log_file: Any, host: str, port: int) -> None:
        self.proc, self._log, self.host, self.port = proc, log_file, host, port
        self._lock = threading.Lock()

    @classmethod
    def start(
        cls,
        *args: str,
        host: str = "127.0.0.1",
        port: int = 0,
        timeout_s: float = 60.0,
        env: dict[str, str] | None = None,
    ) -> SoftPlcProcess:
        """Spawn ``fbpress sim serve --port PORT --host HOST [args...]`` and wait until it listens.

        Raises
        ------
        RuntimeError
            It exited or did not report its port within ``timeout_s`` (its log is in the message).
        """
        cmd = [sys.executable, "-m", "fbpress.runtime.cli", "sim", "serve", "--host", host, "--port", str(port), *args]
        log_file = tempfile.TemporaryFile(mode="w+")  # noqa: SIM115  (lives as long as the process handle)
        proc = subprocess.Popen(
            cmd,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=log_file,
            text=True,
            bufsize=1,
            env={**os.environ, **(env or {})},
        )
        first = _readline(proc, timeout_s)
        try:
            hello = json.loads(first) if first else {}
        except json.JSONDecodeError:
            hello = {}
        if hello.get("event") != "listening":
            proc.kill()
            proc.wait()
            log_file.seek(0)
            raise RuntimeError(f"fbpress sim serve did not start: {first!r}\n{log_file.read()}")
        return cls(proc, log_file, hello["host"], int(hello["port"]))

    def _call(self, msg: dict[str, Any], timeout_s: float = 10.0) -> dict[str, Any]:
        with self._lock:
            if self.proc.poll() is not None:
                raise RuntimeError(f"soft-PLC process exited ({self.proc.returncode})\n{self.log_text()}")
            assert self.proc.stdin is not None
            self.proc.stdin.write(json.dumps(msg) + "\n")
            self.proc.stdin.flush()
            line = _readline(self.proc, timeout_s)
        reply = json.loads(line) if line else {"ok": False, "error": "no reply"}
        if not reply.get("ok"):
            raise RuntimeError(f"soft-PLC refused {msg.get('cmd')}: {reply.get('error')}")
        return reply

    def inject(self, name: str, **params: Any) -> None:
        self._call({"cmd": "inject", "name": name, "params": params})

    def clear(self, name: str | None = None) -> None:
        self._call({"cmd": "clear", "name": name})

    def set_inputs(self, **values: bool) -> None:
        self._call({"cmd": "set_inputs", "values": values})

    def pulse_reset(self, duration_s: float = 0.05) -> None:
        self._call({"cmd": "pulse_reset", "duration_s": duration_s})

    def status(self) -> dict[str, Any]:
        return self._call({"cmd": "status"})["status"]

    def plant_response(self, t0_s: float, t1_s: float | None = None) -> dict[str, Any] | None:
        """:meth:`RealtimeSim.plant_response` of the served soft-PLC (plant time)."""
        return self._call({"cmd": "plant_response", "t0_s": t0_s, "t1_s": t1_s})["plant_response"]

    def stop(self, timeout_s: float = 10.0) -> dict[str, Any] | None:
        """Ask it to stop (SIGTERM if it does not answer); returns its final status if it gave one."""
        final = None
        if self.proc.poll() is None:
            try:
                final = self._call({"cmd": "stop"}, timeout_s).get("status")
            except (RuntimeError, OSError, ValueError):
                self.proc.terminate()
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        return final

    def log_text(self) -> str:
        self._log.flush()
        self._log.seek(0)
        return self._log.read()


def _readline(proc: subprocess.Popen, timeout_s: float) -> str:
    """One line of the child's stdout, or '' on EOF / time-out (never blocks past ``timeout_s``)."""
    box: list[str] = []
    th = threading.Thread(target=lambda: box.append(proc.stdout.readline()), daemon=True)  # type: ignore[union-attr]
    th.start()
    th.join(timeout_s)
    return box[0].strip() if box else ""


def serve_as_process(sim: RealtimeSim, **kwargs: Any) -> dict[str, Any]:
    """:func:`serve_forever` as a process's main: SIGTERM/SIGINT stop it, and the GIL switch interval is short.

    The runner holds the GIL for up to a few ms when it catches up; a short switch interval bounds
    how long an S7 request waits for it (the default is 5 ms), and tighter still when answers are timed
    to an S7 model.
    """
    stop = threading.Event()

    def _on_signal(signum: int, _frame: object) -> None:
        stop.set()

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, _on_signal)
    sys.setswitchinterval(5e-4 if sim.s7_timing_label == "ideal" else 1e-4)
    return serve_forever(sim, stop_event=stop, **kwargs)


def serve_forever(
    sim: RealtimeSim,
    *,
    duration_s: float | None = None,
    control: bool = True,
    out=None,
    stop_event: threading.Event | None = None,
) -> dict[str, Any]:
    """Run ``sim`` in the foreground: print the bound port, obey control lines, stop on the event or duration.

    ``out`` receives JSON lines: ``{"event": "listening", ...}`` first, one reply per
    control line, ``{"event": "stopped", ...}`` last.
    """
    out = out or sys.stdout
    stop_event = stop_event or threading.Event()
    write_lock = threading.Lock()

    def emit(obj: dict[str, Any]) -> None:
        with write_lock:
            out.write(json.dumps(obj, default=str) + "\n")
            out.flush()

    port = sim.start()
    # What exists now (numpy, numba, the plant, the server) lives as long as the process: frozen out of the
    # collector, a full collection no longer walks it and holds the GIL the scan thread needs for
    # milliseconds (an S7-1200 does not pause; the soak saw stale heartbeats with no host stall).
    gc.collect()
    gc.freeze()
    emit({"event": "listening", "host": sim.host, "port": port, "pid": os.getpid()})
    if control:
        threading.Thread(
            target=_control_loop, args=(sim, sys.stdin, emit, stop_event), name="sim-control", daemon=True
        ).start()
    deadline = None if duration_s is None else time.monotonic() + duration_s
    while not stop_event.is_set():
        if deadline is not None and time.monotonic() >= deadline:
            break
        if sim.error is not None:
            break
        stop_event.wait(0.05 if deadline is None else max(0.0, min(0.05, deadline - time.monotonic())))
    final = sim.stop()
    emit({"event": "stopped", "status": final})
    stop_event.set()
    return final


def _control_loop(sim: RealtimeSim, stream, emit, stop_event: threading.Event) -> None:
    for line in stream:
        line = line.strip()
        if not line:
            continue
        msg: dict[str, Any] = {}
        try:
            msg = json.loads(line) if line.startswith("{") else _parse_text_command(line)
            emit(_handle_control(sim, msg))
        except Exception as exc:  # a bad control line is answered, never fatal
            emit({"ok": False, "error": f"{type(exc).__name__}: {exc}"})
        if msg.get("cmd") == "stop":
            stop_event.set()  # after the reply, so the caller's one-line read gets the reply, not "stopped"
            return


def _parse_text_command(line: str) -> dict[str, Any]:
    """Human form: ``inject NAME[:k=v,...]``, ``clear [NAME]``, ``set k=v ...``, ``reset``, ``status``, ``stop``."""
    from fbpress.hil_sim.scenarios import parse_scenario

    word, _, rest = line.partition(" ")
    rest = rest.strip()
    if word == "inject":
        spec = parse_scenario(rest)
        return {"cmd": "inject", "name": spec.name, "params": spec.model_dump(exclude={"name"}, exclude_unset=True)}
    if word == "clear":
        return {"cmd": "clear", "name": rest or None}
    if word == "set":
        values = {}
        for kv in rest.split():
            k, _, v = kv.partition("=")
            values[k] = v.lower() in ("1", "true", "on", "yes")
        return {"cmd": "set_inputs", "values": values}
    if word == "reset":
        return {"cmd": "pulse_reset"}
    return {"cmd": word}


def _handle_control(sim: RealtimeSim, msg: dict[str, Any]) -> dict[str, Any]:
    cmd = msg.get("cmd")
    if cmd == "inject":
        sim.inject(msg["name"], **(msg.get("params") or {}))
    elif cmd == "clear":
        sim.clear(msg.get("name"))
    elif cmd == "set_inputs":
        sim.set_inputs(**(msg.get("values") or {}))
    elif cmd == "pulse_reset":
        sim.pulse_reset(float(msg.get("duration_s", 0.05)))
    elif cmd == "status":
        return {"ok": True, "status": sim.status()}
    elif cmd == "plant_response":
        return {"ok": True, "plant_response": sim.plant_response(float(msg["t0_s"]), msg.get("t1_s"))}
    elif cmd == "stop":
        # The final status follows as the "stopped" event once the sim has stopped; this is a snapshot,
        # with the process's stalls (what a soak judges its faults by)
        return {"ok": True, "status": {**sim.status(), "lag_episodes": sim.lag_episodes()}}
    else:
        raise ScenarioError(
            f"unknown control command {cmd!r} (inject, clear, set_inputs, pulse_reset, status, plant_response, stop)"
        )
    return {"ok": True}


__all__: Sequence[str] = ("RealtimeSim", "SoftPlcProcess", "serve_forever")
