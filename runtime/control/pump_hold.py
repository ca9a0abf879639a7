"""BL: the servo pump keeps the fast cylinders carrying the slide while YB1 blanks.

In the paper's allocation P1 stops at BL entry, which hands the slide's weight to a main cylinder
of soft, near-0-bar oil (the slide all but stops before contact) and starts FR with no
back-pressure (the gravity fall).  :class:`PumpHold` runs P1 through BL as a flow follower with a
pressure trim at the pressure that carried the slide in DT, and guards the FR hand-over
(``BACKPRESSURE_TIMEOUT``).  Off by default; why and how: docs/beyond-paper.md ("Pump hold").
Pure Python floats, no allocation per cycle.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from fbpress.runtime.faults import ControlFaultError, FaultCode

__all__ = ["PumpHold", "PumpHoldConfig"]


class PumpHoldConfig(BaseModel):
    """BL: P1 follows the slide and holds the fast cylinders at the slide's weight."""

    model_config = ConfigDict(extra="forbid")

    enabled: bool = Field(
        False,
        description="in BL, run P1 at the flow that follows the target speed plus a pressure trim to "
        "(m·g + F_breakaway)/A_f + margin_Pa, instead of 0 rpm (the slide's weight stays on the fast cylinders; "
        "FR starts with back-pressure built)",
    )
    margin_Pa: float = Field(
        0.0,
        ge=-50e5,
        le=50e5,
        allow_inf_nan=False,
        description="hold pressure above (m·g + F_breakaway)/A_f [Pa]",
    )
    gain_rpm_per_Pa: float = Field(
        2e-4,
        ge=0.0,
        allow_inf_nan=False,
        description="pressure trim [rpm/Pa] (2e-4 = 20 rpm/bar, as the FA pre-load)",
    )
    build_timeout_s: float = Field(
        0.3,
        gt=0.0,
        le=10.0,
        allow_inf_nan=False,
        description="from this long after BL entry the fast pressure must stay within tolerance_Pa of the hold "
        "pressure, else BACKPRESSURE_TIMEOUT [s]",
    )
    tolerance_Pa: float = Field(
        10e5,
        gt=0.0,
        allow_inf_nan=False,
        description="allowed shortfall of the fast pressure [Pa] (breakthrough's jump dips it by ≈ 4 bar)",
    )
    dip_time_s: float = Field(
        0.1,
        ge=0.0,
        le=1.0,
        allow_inf_nan=False,
        description="a shortfall beyond tolerance_Pa counts once it has lasted this long [s] (0.1 = one period of "
        "the fast oil column's ≈ 11 Hz mode: the slide's jump at breakthrough dips the pressure for one swing of "
        "it); the BL → FR release is checked at once, whatever this is",
    )


class PumpHold:
    """``n = n_ff(v_target) + K·(p_hold − p_f)``, limited and slew-limited.

    Parameters
    ----------
    config : PumpHoldConfig
        Margin and gain.
    hold_Pa : float
        ``(m·g + F_breakaway)/A_f`` of the press (the margin is added here).
    carry_Pa : float
        ``(m·g − F_breakaway)/A_f``: what carries the slide moving down (the release check).
    rpm_per_m_s : float
        Pump speed per unit of slide speed, ``60·A_f/D_p`` [rpm·s/m].
    max_rpm, slew_rpm_s : float
        P1's speed and slew limits.

    Attributes
    ----------
    rpm : float
        The last command.
    limited : bool
        The last command was cut by the speed or slew limit (the PLC then must not run the trim on).
    """

    __slots__ = (
        "_carry", "_gain", "_hold", "_k_v", "_max", "_slew", "config", "elapsed_s", "limited", "rpm", "short_s",
    )

    def __init__(
        self,
        config: PumpHoldConfig,
        hold_Pa: float,
        carry_Pa: float,
        rpm_per_m_s: float,
        max_rpm: float,
        slew_rpm_s: float,
    ) -> None:
        self.config = config
        self._hold = hold_Pa + config.margin_Pa
        self._carry = carry_Pa
        self._gain = config.gain_rpm_per_Pa
        self._k_v = rpm_per_m_s
        self._max = max_rpm
        self._slew = slew_rpm_s
        self.rpm = 0.0
        self.elapsed_s = 0.0
        self.short_s = 0.0
        self.limited = False

    @property
    def gain_rpm_per_Pa(self) -> float:  # noqa: N802 - unit suffix
        """The pressure trim's gain K [rpm/Pa]."""
        return self._gain

    def reset(self, rpm: float) -> None:
        """BL entry: continue from the pump's last command ``rpm`` (the slew limit starts there)."""
        self.rpm = rpm
        self.elapsed_s = 0.0
        self.short_s = 0.0

    def check_release(self, fast_Pa: float) -> None:
        """BL → FR: raise ``ControlFaultError`` unless the fast pressure carries the slide."""
        need = self._carry - self.config.tolerance_Pa
        if fast_Pa < need:
            raise ControlFaultError(
                FaultCode.BACKPRESSURE_TIMEOUT,
                f"fast pressure {fast_Pa / 1e5:.1f} bar at the end of BL, below the {need / 1e5:.1f} bar that "
                "carries the slide: not released into FR",
            )

    def check_build(self, fast_Pa: float, dt: float) -> None:
        """One BL cycle of the build-up watch: raise unless the pressure is built once it should be.

        The shortfall must have lasted ``dip_time_s``: the pressure's dip as the slide jumps at
        breakthrough is a transient of the fast oil column, not a pressure that cannot be built
        (and the release into FR is checked at once by :meth:`check_release`).

        Raises
        ------
        fbpress.runtime.faults.ControlFaultError
            ``BACKPRESSURE_TIMEOUT`` once ``build_timeout_s`` have passed in BL
            with the fast pressure short of the hold pressure by more than
            ``tolerance_Pa`` for ``dip_time_s``.
        """
        self.elapsed_s += dt
        short = self._hold - fast_Pa
        self.short_s = self.short_s + dt if short > self.config.tolerance_Pa else 0.0
        if self.elapsed_s >= self.config.build_timeout_s and self.short_s >= self.config.dip_time_s - 1e-9:
            raise ControlFaultError(
                FaultCode.BACKPRESSURE_TIMEOUT,
                f"fast pressure {fast_Pa / 1e5:.1f} bar, {short / 1e5:.1f} bar short of the hold pressure "
                f"for {self.short_s:.3f} s, {self.elapsed_s:.3f} s into BL",
            )

    def update(self, target_m_s: float, fast_Pa: float, dt: float) -> float:
        """One cycle: the pump command [rpm] (inputs checked by the caller; :meth:`check_build` first)."""
        raw = self._k_v * target_m_s + self._gain * (self._hold - fast_Pa)
        step = self._slew * dt
        last = self.rpm
        n = min(max(raw, last - step, -self._max), last + step, self._max)
        self.limited = n != raw
        self.rpm = n
        return n
