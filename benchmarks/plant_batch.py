"""Plant stepping cost: P = 1 real-time path, and a population of 64 plants vs 64 separate plants.

Workload: the inputs of one open-loop cycle of the default plant (``fbpress.hil_sim.cycle``: FA, DT,
BL with tool contact and breakthrough, decompression, FR with ejection), replayed in steps of
one sensor sample (5 substeps of 100 µs), sensor sampling included.

Prints, per case, the median over ``--repeat`` runs of the wall time per substep, the
real-time factor for P = 1 (10 kHz) and the population/separate ratio per plant-step.

    .venv/bin/python benchmarks/plant_batch.py [--repeat 5] [--population 64]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from fbpress.hil_sim.cycle import run_open_loop_cycle
from fbpress.hil_sim.plant import Plant, PlantConfig, PlantInputs
from fbpress.hil_sim.plant.backends import numba_available


def _inputs(P: int, rows) -> list[PlantInputs]:
    out = []
    for rpm, mA, pre, dec, ej, forces in rows:
        u = PlantInputs.zeros(P)
        u.pump_rpm_cmd[:] = rpm
        u.valve_mA[:] = mA
        u.prefill_open[:] = pre
        u.decompress_open[:] = dec
        u.eject_enable[:] = ej
        u.forces_cmd[:] = forces
        out.append(u)
    return out


def _replay(plants: list[Plant], inputs: list[PlantInputs], n_sub: int) -> float:
    """Wall seconds to replay the inputs into every plant (reset first)."""
    for p in plants:
        p.reset()
    t0 = time.perf_counter()
    for u in inputs:
        for p in plants:
            p.step(u, n_sub)
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--population", type=int, default=64)
    args = ap.parse_args()
    P = args.population
    cfg = PlantConfig()
    tr = run_open_loop_cycle(cfg, trace=True)["trace"]
    rows, n_sub = tr["inputs"], tr["n_substeps"]
    substeps = len(rows) * n_sub
    dt = 1e-4
    print(
        f"workload: one open-loop cycle, {len(rows)} steps × {n_sub} substeps of {dt * 1e6:.0f} µs "
        f"= {substeps * dt:.2f} s simulated; median of {args.repeat} runs"
    )

    one = [Plant(cfg, dt=dt, backend="python")]
    u1 = _inputs(1, rows)
    t1 = statistics.median(_replay(one, u1, n_sub) for _ in range(args.repeat))
    us1 = t1 / substeps * 1e6
    print(f"P = 1 (python backend):           {us1:7.2f} µs/substep   real-time factor {1e6 * dt / us1:5.1f}×")

    separate = [Plant(cfg, dt=dt, backend="python") for _ in range(P)]
    ts = statistics.median(_replay(separate, u1, n_sub) for _ in range(max(1, args.repeat // 2)))
    us_sep = ts / substeps / P * 1e6
    print(f"{P} separate P = 1 plants:        {us_sep:7.2f} µs/plant-step")

    if not numba_available():
        print("numba not installed: no population backend to compare")
        return 1
    t0 = time.perf_counter()
    pop = [Plant([cfg] * P, dt=dt, backend="numba")]
    uP = _inputs(P, rows)
    pop[0].step(uP[0], 1)
    print(f"numba backend ready in {time.perf_counter() - t0:.2f} s (compile or load from cache)")
    tp = statistics.median(_replay(pop, uP, n_sub) for _ in range(args.repeat))
    us_pop = tp / substeps / P * 1e6
    print(f"one Plant with P = {P} (numba):    {us_pop:7.3f} µs/plant-step   ({tp / substeps * 1e6:.1f} µs/substep)")
    print(f"ratio separate / population:      {us_sep / us_pop:7.1f}×   (target ≥ 20×)")

    one_nb = [Plant(cfg, dt=dt, backend="numba")]
    tn = statistics.median(_replay(one_nb, u1, n_sub) for _ in range(args.repeat))
    print(f"P = 1 (numba backend, for info):  {tn / substeps * 1e6:7.2f} µs/substep")
    # both backends must have produced the same plant
    assert np.allclose(pop[0].x, one[0].x[0], rtol=0, atol=1e-12)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
