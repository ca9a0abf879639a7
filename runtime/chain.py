"""The control chain: estimate → supervise → stage → control, for one press, with no I/O.

:class:`ControlChain` is the part of a cycle between the PLC read and the PLC write. The
service's :class:`~fbpress.runtime.loop.ControlLoop` calls it every cycle, and GA tuning
(:mod:`fbpress.tuning.tune.sim`) evaluates candidates with it, so the gains are tuned on the
chain the press runs. No link, no clock, no logging: the caller hands in the decoded PLC state
and the times, and gets the command block back.

A cycle is split where its stage becomes known: :meth:`sense` (estimate, supervise, stage
machine), then :meth:`act` (the phased controller, or the safe output). Tuning pickles the chain
between the two to give each candidate its own copy with other gains for the stage just entered.
"""

from __future__ import annotations

import math

from fbpress.runtime.config import PressConfig
from fbpress.runtime.control.learning import build_learning
from fbpress.runtime.control.phased import PhasedController
from fbpress.runtime.control.pid import Pid, PidGains
from fbpress.runtime.faults import ControlFaultError, FaultCode
from fbpress.runtime.plc.hardware import PressCommand, PressState
from fbpress.runtime.plc.layout import RING_SLOTS, ring_stamp
from fbpress.runtime.plc.sample_clock import heartbeat_steps, plc_sample_interval, tolerated_lag_s
from fbpress.runtime.stroke.estimator import VelocityEstimator
from fbpress.runtime.stroke.motion import MotionSupervisor
from fbpress.runtime.stroke.profile import RampClock, SpeedProfile
from fbpress.runtime.stroke.stages import (
    MOTION_STAGES,
    Stage,
    StageInputs,
    StageMachine,
    StepResult,
    control_stage,
    k_s,
)
from fbpress.runtime.stroke.supervision import Supervisor

__all__ = ["ControlChain", "stage_controller"]


def stage_controller(config: PressConfig, stage: str, gains: PidGains | None = None):
    """The controller the chain runs in ``stage``, optionally with other gains.

    Parameters
    ----------
    config : PressConfig
        Its ``control.<stage>`` PID config (and ``bl_controller``/``fuzzy`` for BL).
    stage : {"FA", "DT", "BL", "FR"}
        The stage, by its name in the config.
    gains : PidGains, optional
        Replaces the configured gains (everything else of the PID config is kept).

    Returns
    -------
    fbpress.runtime.control.pid.Pid or fbpress.runtime.control.fuzzy_pid.FuzzyPid
    """
    pid_cfg = getattr(config.control, stage)
    if gains is not None:
        pid_cfg = pid_cfg.model_copy(update={"gains": gains})
    if stage == "BL" and config.bl_controller == "fuzzy":
        from fbpress.runtime.control.fuzzy_pid import FuzzyPid

        return FuzzyPid(pid_cfg, config.fuzzy)
    return Pid(pid_cfg)


class ControlChain:
    """One press's per-cycle decision, from decoded PLC data to the command block.

    Parameters
    ----------
    config : PressConfig
        The runtime config.
    bl_controller : StageController, optional
        Replaces the BL controller (else built from ``config.bl_controller``).

    Attributes
    ----------
    machine : StageMachine
        The stage machine; it lives as long as the chain (a reload keeps it).
    result : StepResult
        The stage machine's step of the current cycle (after :meth:`sense`).
    fault : FaultCode
        The current cycle's supervision verdict (timing, link and data).
    speed_m_s, target_m_s : float
        The current cycle's speed estimate (predicted to when the command acts, ``estimator.lead``)
        and the profile's target now (recorded and supervised).
    command_target_m_s, feedforward_target_m_s : float
        The target the controller's PID got (for when the command acts) and the one its flow
        feed-forward was computed for (further ahead by ``actuators.pump_lag_s`` in the pump's stages);
        left at the last motion cycle's outside one.
    position_m : float
        The current cycle's position as the stage machine and the profile see it (predicted likewise).
    lead_s : float
        How far ahead of the latest sample the current cycle's prediction looks [s].
    samples : int
        Position samples the estimator took this cycle (the PLC's ring brings every one since the last).
    write_delay_s, read_delay_s : float
        The link's typical write and read delays [s] (the loop sets them from the link measured at start,
        before the first cycle; 0: none).
    controller_error : str or None
        Why the controller refused the current cycle (the caller logs it), else None.
    """

    def __init__(self, config: PressConfig, *, bl_controller=None, period_s: float | None = None) -> None:
        self.machine = StageMachine(config.stages)
        self.inputs = StageInputs()
        self._bl_override = bl_controller
        self.result: StepResult | None = None
        self.fault = FaultCode.NONE
        self.speed_m_s = 0.0
        self.position_m = 0.0
        self.target_m_s = 0.0
        self.command_target_m_s = 0.0
        self.feedforward_target_m_s = 0.0
        self.lead_s = 0.0
        self.samples = 0
        self.write_delay_s = 0.0
        self.read_delay_s = 0.0
        self.controller_error: str | None = None
        self._hb_count = 0  # heartbeat steps taken since sampling started (unwrapped)
        self._offset_min = math.inf  # lowest (answer time − sample time on the heartbeat clock) seen
        self._internal_fault = FaultCode.NONE
        self._commanded_stage = Stage.IDLE  # the stage whose target the last act() commanded (IDLE: none)
        self._last_sample_req_t = self._last_sample_t = 0.0
        self._last_sample_hb: int | None = None
        self._age_s = 0.0
        self._ramp_lead_s = 0.0  # how far past the cycle's start the profile's clock is read (estimator.lead)
        self._position_sample = 0.0  # the latest sample's position (the profile's target now is read at it)
        self._sample_fault = FaultCode.NONE  # a ring sample this cycle found implausible
        self._last_sample_dt = 0.0  # the interval the read's own sample was taken over
        self.configure(config, period_s)

    # ------------------------------------------------------------------
    def configure(self, config: PressConfig, period_s: float | None = None) -> None:
        """Build everything of ``config`` but the stage machine (a new config between strokes).

        ``period_s``: the loop's period when it is not the config's own (``rate_hz = "auto"``, fixed
        by the link measured at start).
        """
        self.config = config
        self.period = config.loop.period_s if period_s is None else period_s
        self.estimator = VelocityEstimator(config.estimator)
        self.profile = SpeedProfile(config.profile)
        self._pump_lag_s = config.control.actuators.pump_lag_s
        self.ramp = RampClock(config.profile)
        self.supervisor = Supervisor(config.supervision)
        self.motion = MotionSupervisor(config.supervision, config.control.actuators.main_cylinder_area_m2)
        self._sample_lag_s = tolerated_lag_s(config.supervision.stale_cycles, self.period)
        bl = self._bl_override
        if bl is None and config.bl_controller == "fuzzy":
            bl = stage_controller(config, "BL")
        # a new config (a new part: new stage positions) starts learning afresh
        learning = build_learning(
            config.learning, config.stages, self.profile, config.control.actuators, self.period,
            self.write_delay_s + self.read_delay_s,
        )
        self.controller = PhasedController(config.control, bl_controller=bl, learning=learning, measured_pressures=True)

    def fit_link(self, period_s: float, write_delay_s: float, read_delay_s: float) -> None:
        """The loop's period and the link's typical delays, measured at start: rebuild what depends on them.

        Called once, before the first cycle (the loop after its link measurement; the tuner's timeline
        the same way).
        """
        self.write_delay_s, self.read_delay_s = write_delay_s, read_delay_s
        # only when something was built for another period or delay: the loop froze its heap before
        # connecting, and a rebuild leaves the start-up objects as garbage for the first collection
        if period_s != self.period or self.config.learning.enabled:
            self.configure(self.config, period_s)

    def use_gains(self, stage: str, gains: PidGains) -> None:
        """Give ``stage`` a fresh controller with ``gains`` (the phased controller resets it on entry)."""
        self.controller.controllers[Stage[stage]] = stage_controller(self.config, stage, gains)

    def anchor(self, t: float) -> None:
        """Before the first sample: the PC's clock of the 'last sample' is one period before ``t``."""
        self._last_sample_req_t = self._last_sample_t = t - self.period

    def start_sampling(self, st: PressState, t_request: float, t_answer: float) -> None:
        """A first sample after connecting (``st``): the estimator starts at its position."""
        if math.isfinite(st.position_m):
            self.estimator.reset(st.position_m)
            self._last_sample_req_t, self._last_sample_t = t_request, t_answer
            self._last_sample_hb = st.plc_heartbeat
            self._hb_count = 0
            self._offset_min = math.inf
            self.position_m = st.position_m

    # ------------------------------------------------------------------
    def timing_fault(self, lateness_s: float) -> FaultCode:
        """The cycle's timing verdict, or a controller error carried from the last cycle."""
        fault = self.supervisor.check_timing(lateness_s, self.period) or self._internal_fault
        self._internal_fault = FaultCode.NONE
        return fault

    def sense(
        self, st: PressState, t_s: float, t_request: float, t_answer: float, dt: float, link_ok: bool, fault: FaultCode
    ) -> StepResult:
        """Estimate, supervise, step the stage machine.

        Parameters
        ----------
        st : PressState
            The cycle's decoded PLC data (the last good one when the read failed).
        t_s : float
            The cycle's time on the loop clock [s].
        t_request, t_answer : float
            When the read was sent and answered (the PC's clock) [s].
        dt : float
            Measured period since the previous cycle [s].
        link_ok : bool
            The read landed: ``st`` holds this cycle's data.
        fault : FaultCode
            What the caller already knows (timing, link); ``NONE`` when healthy.

        Returns
        -------
        StepResult
            The stage machine's step (the same object every cycle).
        """
        est = self.estimator
        speed = est.speed_m_s
        dt_sample = 0.0
        self.samples = 0
        self._sample_fault = FaultCode.NONE
        self._last_sample_dt = 0.0
        if link_ok and math.isfinite(st.position_m):
            # only a fresh sample updates the estimate, over the time since the last one it took
            dt_sample = self._sample_interval(t_request, t_answer, st.plc_heartbeat)
            if dt_sample > 0.0:
                speed = self._take_samples(st, dt_sample, t_answer)
                self._last_sample_req_t, self._last_sample_t = t_request, t_answer
                self._last_sample_hb = st.plc_heartbeat
        # what the command is computed for: the state when it acts, not when the PLC sampled
        lead = self.config.estimator.lead
        self._age_s = self._sample_age_s(t_answer)
        position = st.position_m if math.isfinite(st.position_m) else 0.0
        self._position_sample = position
        speed_now = speed
        if lead != "none" and est.ready and math.isfinite(st.position_m):
            self.lead_s = self._lead_s(t_answer)
            # the profile's clock looks to the same moment: the sample's time plus the lead, counted from the
            # read's request (the cycle's start, where the stage machine's clock stands)
            self._ramp_lead_s = max(t_answer - t_request - self._age_s + self.lead_s, 0.0)
            x_pred, v_pred = est.predict(self.lead_s)
            if math.isfinite(x_pred) and math.isfinite(v_pred):
                position = x_pred
                if lead == "link":
                    speed = v_pred
        else:
            self.lead_s = self._ramp_lead_s = 0.0
        # a position step is judged over the time between its two samples, not between two cycle starts:
        # an answer that comes 15 ms late carries 15 ms more travel and is not a spike
        if link_ok and not fault:
            # the read's own sample is judged over the time since the sample before it (a ring sample or
            # the last read's)
            step_dt = self._last_sample_dt if self._last_sample_dt > 0.0 else dt
            fault = self._sample_fault or self.supervisor.check_data(st, speed_now, self.target_m_s, step_dt)
        if link_ok and not fault:
            # does the press answer the last cycle's command (its stage and target) on good data?
            fault = self.motion.check(self._commanded_stage, self.target_m_s, speed_now, st.main_pressure_Pa, dt)
        inp = self.inputs
        inp.t_s = t_s
        inp.position_m = position
        inp.speed_m_s = speed
        inp.auto_mode = st.auto_mode
        inp.cycle_start = st.cycle_start
        inp.slug_detected = st.slug_detected
        inp.estop = st.estop
        inp.fault_latched = st.fault_latched
        inp.pc_watchdog_tripped = st.pc_watchdog_tripped
        inp.fault_reset = st.fault_reset
        inp.supervision_fault = fault
        self.fault = fault
        self.speed_m_s = speed
        self.position_m = position
        self.result = self.machine.step(inp)
        return self.result

    def act(self, st: PressState, dt: float, cmd: PressCommand) -> None:
        """The phased controller toward the profile's target in a motion stage, else the safe output.

        ``st`` is the cycle's data, as given to :meth:`sense`. Fills ``cmd`` (all but
        ``stroke_count``). A controller that refuses its input leaves the
        safe output, names why in :attr:`controller_error` and faults the next cycle.
        """
        res = self.result
        stage = res.stage
        self.controller_error = None
        self._commanded_stage = Stage.IDLE
        if stage in MOTION_STAGES and not self.fault:
            # FA's ramp may wait for lift-off (RampClock); other stages run on their time in stage
            pos = self.position_m
            t_ramp = self.ramp.ramp_time(stage, res.time_in_stage_s, self.speed_m_s, pos)
            # the target is the profile's now (recorded, supervised); the command is for when it acts
            # (estimator.lead: the predicted position, the profile's clock as far ahead)
            target = self.profile.target(stage, self._position_sample, t_ramp)
            t_cmd = t_ramp + self._ramp_lead_s if t_ramp > 0.0 else t_ramp
            target_cmd = self.profile.target(stage, pos, t_cmd) if self.lead_s > 0.0 else target
            cs = control_stage(stage)
            # the pump's flow feed-forward looks its own lag further ahead (actuators.pump_lag_s); not in
            # FA's wait for lift-off (t_ramp 0: the pre-load's pressure loop, no ramp to lead)
            tau = self._pump_lag_s if cs is not Stage.BL and t_ramp > 0.0 else 0.0
            pos_ff, t_ff = pos + self.speed_m_s * tau, t_cmd + tau
            target_ff = self.profile.target(stage, pos_ff, t_ff) if tau > 0.0 else target_cmd
            self.command_target_m_s, self.feedforward_target_m_s = target_cmd, target_ff
            try:
                out = self.controller.update(
                    cs, target_cmd, self.speed_m_s, dt, pos, state=st, ff_target_m_s=target_ff
                )
            except ValueError as exc:
                # a controller that found the press unfit (ControlFaultError) names the fault; else INTERNAL
                code = exc.code if isinstance(exc, ControlFaultError) else FaultCode.INTERNAL
                self.target_m_s = 0.0
                cmd.make_safe(code)
                self.controller.update(None, 0.0, 0.0, dt)
                self._internal_fault = code
                self.controller_error = str(exc)
            else:
                cmd.pump_rpm, cmd.valve_mA = out.pump_rpm, out.valve_mA
                cmd.damping_rpm_per_Pa = self.controller.damping_rpm_per_Pa
                cmd.damping_ref_Pa = self.controller.damping_ref_Pa
                self._preview(stage, st, pos, t_cmd, target_cmd, cmd, pos_ff, t_ff, target_ff)
                cmd.k_fa, cmd.k_dt, cmd.k_bl, cmd.k_fr = k_s(stage)
                cmd.controller_active = True
                cmd.fault_code = 0
                self.target_m_s = target
                self._commanded_stage = stage
        else:
            self.target_m_s = 0.0
            self.controller.update(None, 0.0, 0.0, dt)
            cmd.make_safe(res.fault_code if stage in (Stage.FAULT, Stage.HALT) else self.fault)
        cmd.stage = int(stage)

    def _preview(
        self,
        stage: Stage,
        st: PressState,
        pos: float,
        t_ramp: float,
        target: float,
        cmd: PressCommand,
        pos_ff: float,
        t_ff: float,
        target_ff: float,
    ) -> None:
        """The command preview (``control.preview``): the feed-forward's rate along the profile.

        The PLC plays ``command + rate × (heartbeat − start) × tick`` (up to ``preview_max_s``) between
        two blocks; ``start`` is the heartbeat of the sample this command was computed from. The flow
        feed-forward's rate is read where that feed-forward was (``*_ff``: ahead by the pump's lag).
        """
        cc = self.config.control
        if cc.preview == "none":
            cmd.pump_rpm_per_s = cmd.valve_mA_per_s = cmd.preview_s = 0.0
            return
        h = self.config.plc.heartbeat_period_s
        accel = (self.profile.target(stage, pos + self.speed_m_s * h, t_ramp + h) - target) / h
        if t_ff == t_ramp:  # no lead over the pump's lag: the same point
            accel_ff = accel
        else:
            accel_ff = (self.profile.target(stage, pos_ff + self.speed_m_s * h, t_ff + h) - target_ff) / h
        cs = control_stage(stage)
        ff = self.controller.feedforward_for
        rate = (ff(cs, target_ff + accel_ff * h) - ff(cs, target_ff)) / h
        gain = cmd.damping_rpm_per_Pa
        if gain > 0.0 and cs is not Stage.BL:
            # the PLC damps the fast pressure's change since the sample; the pressure the profile needs
            # (the load model) changes too over the block's life: regulate about its course, not its start
            T = self.period
            v1 = self.profile.target(stage, pos + self.speed_m_s * T, t_ramp + T)
            a1 = (self.profile.target(stage, pos + self.speed_m_s * (T + h), t_ramp + T + h) - v1) / h
            load = self.controller.load_pressure_Pa
            rate += gain * (load(v1, a1) - load(target, accel)) / T
        rate = rate if math.isfinite(rate) else 0.0
        if cs is Stage.BL:
            cmd.pump_rpm_per_s, cmd.valve_mA_per_s = 0.0, rate
        else:
            cmd.pump_rpm_per_s, cmd.valve_mA_per_s = rate, 0.0
        # the ramp starts where this block is expected to land: the sample's age and the write's delay on
        cmd.preview_start_hb = st.plc_heartbeat + round((self._age_s + self.write_delay_s) / h)
        cmd.preview_s = cc.preview_max_s

    @property
    def internal_fault(self) -> FaultCode:
        """The fault a controller error of this cycle hands to the next one (``NONE`` if none)."""
        return self._internal_fault

    # ------------------------------------------------------------------
    def _take_samples(self, st: PressState, dt_sample: float, t_answer: float) -> float:
        """Feed the estimator every sample since the last one it took; return its speed.

        On the heartbeat clock the PLC's ring holds the samples between the last one and this
        cycle's (each in the slot of its heartbeat, stamped with its low 16 bits); a slot whose stamp
        is not its heartbeat's (not yet written, overwritten, a PLC without the ring) is skipped, and
        its time goes to the next sample taken. The cycle's own sample is always the last one.
        """
        est = self.estimator
        p = self.config.plc
        hb = st.plc_heartbeat
        steps = 1
        if p.sample_clock == "plc_heartbeat" and self._last_sample_hb is not None:
            steps = heartbeat_steps(hb, self._last_sample_hb)
            tick = p.heartbeat_period_s
            # the ring only when the heartbeat clock was accepted for this interval (else one sample over dt_sample)
            if steps > 1 and abs(dt_sample - steps * tick) <= 1e-9 * steps:
                stamps, ring_m = st.ring_stamp, st.ring_position_m
                first_back = min(steps, RING_SLOTS) - 1  # the oldest sample the ring still holds
                pending = steps - first_back - 1  # ticks from the last sample taken to the one before it
                for back in range(first_back, 0, -1):
                    pending += 1
                    h = hb - back
                    i = h % RING_SLOTS
                    x = ring_m[i]
                    if stamps[i] == ring_stamp(h) and math.isfinite(x):
                        # judged like the read's own sample (range, step, stuck), at the PLC's sampling
                        code = self.supervisor.check_sample(x, pending * tick, self.target_m_s)
                        if code:
                            # the cycle faults: neither this sample nor the ring's later ones are fed
                            self._sample_fault = code
                            pending += back - 1
                            break
                        est.update(x, pending * tick)
                        self.samples += 1
                        pending = 0
                dt_sample = (pending + 1) * tick
            self._count_heartbeat(max(steps, 0), t_answer, hb)
        self._last_sample_dt = dt_sample
        speed = est.update(st.position_m, dt_sample)
        self.samples += 1
        return speed

    def _count_heartbeat(self, steps: int, t_answer: float, hb: int) -> None:
        """Track the lowest answer-time − sample-time offset (the PC's clock against the heartbeat clock)."""
        self._hb_count += steps
        offset = t_answer - self._hb_count * self.config.plc.heartbeat_period_s
        # a slow leak follows a drift of the two clocks (100 ppm) without giving up the minimum
        leaked = self._offset_min + 1e-4 * steps * self.config.plc.heartbeat_period_s
        self._offset_min = offset if offset < leaked else leaked

    def _sample_age_s(self, t_answer: float) -> float:
        """How old the latest sample was when its answer came [s] (later than the quickest answer seen, on the
        heartbeat clock; 0 without it)."""
        if not math.isfinite(self._offset_min):
            return 0.0
        age = t_answer - self._hb_count * self.config.plc.heartbeat_period_s - self._offset_min
        return age if age > 0.0 else 0.0

    def _lead_s(self, t_answer: float) -> float:
        """How far ahead of the latest sample the command acts [s].

        The sample's age when its answer came (how much later than the quickest answer seen, on the
        heartbeat clock; 0 without it), the write's typical delay, and, without a command preview, half a
        period: the PLC holds that command until the next one lands (with one it ramps it from where it lands).
        """
        hold = 0.0 if self.config.control.preview != "none" else 0.5 * self.period
        lead = self._sample_age_s(t_answer) + self.write_delay_s + hold
        cap = self.config.estimator.lead_max_s
        return lead if lead < cap else cap

    def _sample_interval(self, t_request: float, t_answer: float, heartbeat: int) -> float:
        """Time between this position sample and the last one the estimator took.

        On the PLC's clock when configured (heartbeat steps × its period), so that network and
        PC jitter do not become speed noise; 0 when the PLC has not sampled since (same
        heartbeat). The PC's clock (answer to answer) for the first sample after connecting and
        when it refutes the heartbeat (:mod:`~fbpress.runtime.plc.sample_clock`).
        """
        dt_pc = t_answer - self._last_sample_t
        p = self.config.plc
        if p.sample_clock != "plc_heartbeat" or self._last_sample_hb is None:
            return dt_pc
        dt = plc_sample_interval(
            heartbeat_steps(heartbeat, self._last_sample_hb),
            p.heartbeat_period_s,
            min_s=t_request - self._last_sample_t,
            max_s=t_answer - self._last_sample_req_t,
            lag_s=self._sample_lag_s,
        )
        return dt_pc if math.isnan(dt) else dt
