"""The s7-1200 preset rides through a crowded PLC's communication stalls (lockstep, ``s7-1200-busy``)."""

from __future__ import annotations

from fbpress.hil_sim.lockstep import LockstepSim
from fbpress.runtime.config import PressConfig, load_config, preset_path
from fbpress.runtime.loop import ControlLoop
from fbpress.runtime.stroke.stages import Stage

PRESET = preset_path("s7-1200")
STROKES = 14


def test_a_long_cycle_in_fas_deceleration_does_not_wind_the_speed_loop_into_dt(tmp_path, run_strokes):
    """Seed 1 of the busy timing stalls an exchange for 60 ms as FA's deceleration begins (stroke 13).

    The pressure terms then swing the pump command into its limits for a few cycles; the speed loop's
    integral must not take that excursion in (with back-calculation it rose by ≈ 1000 rpm in one cycle
    and DT was entered at 87 mm/s: OVERSPEED).
    """
    d = load_config(PRESET).model_dump()
    d["telemetry"]["data_dir"] = str(tmp_path)
    cfg = PressConfig.model_validate(d)
    sim = LockstepSim(seed=1, s7_timing="s7-1200-busy", io_timeout_s=cfg.plc.io_timeout_s)
    loop = ControlLoop(cfg, sim.link, sim.clock)
    longest = [0.0]
    last = [None]

    def observe(lp: ControlLoop) -> None:
        t = lp.clock.now()
        if last[0] is not None and lp.machine.stage is Stage.FA:
            longest[0] = max(longest[0], t - last[0])
        last[0] = t

    loop.observer = observe
    run_strokes(sim, loop, STROKES, max_cycles=800 * STROKES)
    assert longest[0] > 0.05  # the busy timing did stall a cycle in FA (else this proves nothing)
    assert loop.stats.faults == [] and loop.stats.strokes == STROKES
