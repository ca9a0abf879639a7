"""The runtime's one config schema, and loading it with errors that point at file and key.

Each module owns the model of its own section (the PID its gains, the stage
machine its thresholds, ...); this module composes them into
:class:`PressConfig`.  Every field has a documented default, so an empty file
is a valid config equal to the built-in defaults (which ``config/press.toml``
spells out).  Unknown keys are errors everywhere (``extra="forbid"``).  Reading the file and
naming file and key in errors is :mod:`fbpress.runtime.tomlfile`'s job.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, PlainValidator, model_validator

from fbpress.runtime.control.fuzzy import FuzzyConfig
from fbpress.runtime.control.learning import LearningConfig
from fbpress.runtime.control.phased import PhasedPidConfig
from fbpress.runtime.plantfloor_config import MetricsConfig, OpcUaConfig
from fbpress.runtime.stroke.estimator import EstimatorConfig
from fbpress.runtime.stroke.profile import ProfileConfig, check_against_stages
from fbpress.runtime.stroke.stages import StageConfig
from fbpress.runtime.stroke.supervision import SupervisionConfig
from fbpress.runtime.telemetry.traces import TelemetryConfig
from fbpress.runtime.tomlfile import ROOT_KEY, TomlError, TomlFileError, merge_toml, read_toml, validate_toml
from fbpress.runtime.tuning_bounds import TuningConfig


class PlcConfig(BaseModel):
    """Where the S7-1200 is and how hard to try talking to it."""

    model_config = ConfigDict(extra="forbid")

    host: str = Field("127.0.0.1", description="PLC IP address (the soft-PLC binds loopback by default)")
    port: int = Field(102, ge=1, le=65535, description="ISO-on-TCP port (102 on a real PLC)")
    rack: int = Field(0, ge=0, le=7, description="S7-1200: rack 0")
    slot: int = Field(1, ge=0, le=31, description="S7-1200: slot 1")
    db_plc_to_pc: int = Field(10, ge=1, le=65535, description="DB number of the plc_to_pc block")
    db_pc_to_plc: int = Field(11, ge=1, le=65535, description="DB number of the pc_to_plc block")
    io_timeout_s: float = Field(
        0.02, ge=0.001, le=5.0,
        description="bound on each read/write (socket timeout; python-snap7's own knobs do nothing)",
    )
    connect_timeout_s: float = Field(1.0, ge=0.01, le=30.0, description="bound on TCP connect + S7 handshake")
    sample_clock: Literal["plc_heartbeat", "pc"] = Field(
        "plc_heartbeat",
        description="time base of the position samples for the speed estimate: 'plc_heartbeat' = heartbeat steps x "
        "heartbeat_period_s (the PLC samples the position and counts the heartbeat in one cyclic interrupt, so PC "
        "and network jitter do not enter the speed); 'pc' = the PC's own cycle clock",
    )
    heartbeat_period_s: float = Field(
        0.001, ge=1e-4, le=0.1, description="period of the PLC's cyclic interrupt that counts plc_heartbeat"
    )
    reconnect_initial_s: float = Field(0.05, ge=0.001, le=10.0, description="first reconnect back-off")
    reconnect_max_s: float = Field(1.0, ge=0.001, le=60.0, description="longest reconnect back-off (doubling)")

    @model_validator(mode="after")
    def _backoff(self) -> PlcConfig:
        if self.reconnect_initial_s > self.reconnect_max_s:
            raise ValueError("reconnect_initial_s must not exceed reconnect_max_s")
        if self.db_plc_to_pc == self.db_pc_to_plc:
            raise ValueError("db_plc_to_pc and db_pc_to_plc must be different DBs")
        return self


def _rate_hz(value: object) -> float | Literal["auto"]:
    """``loop.rate_hz``: a number of Hz in 20..1000, or "auto"."""
    if value == "auto":
        return "auto"
    if isinstance(value, bool) or not isinstance(value, int | float) or not 20.0 <= value <= 1000.0:
        raise ValueError(f'must be a number of Hz in 20..1000 or "auto", got {value!r}')
    return float(value)


class LoopConfig(BaseModel):
    """The fixed-rate cycle."""

    model_config = ConfigDict(extra="forbid")

    rate_hz: Annotated[float | Literal["auto"], PlainValidator(_rate_hz)] = Field(
        500.0,
        description="cycle rate (paper: 500 Hz class); refused at start if the PLC link, measured then, cannot "
        "carry it; 'auto' = the fastest rate the measured link carries (at most rate_max_hz)",
    )
    rate_max_hz: float = Field(500.0, ge=20.0, le=1000.0, description="rate_hz = 'auto' never goes faster")
    rate_margin: float = Field(
        1.25, ge=1.0, le=10.0,
        description="rate_hz = 'auto': a cycle holds this x (read p50 + write p50) + compute_budget_s (and the p99s "
        "within supervision.overrun_cycles - 1 periods); a fixed rate_hz is refused only if it cannot hold them at x 1",
    )
    compute_budget_s: float = Field(
        0.00025, ge=0.0, le=0.05, description="the cycle's compute in the rate check (p99 at 500 Hz: ≈ 0.2 ms)"
    )
    link_probe_exchanges: int = Field(
        50, ge=0, le=10_000,
        description="write+read pairs timed on the first connection (0 = no check; rate_hz must be a number)",
    )
    sched_fifo: bool = Field(False, description="request SCHED_FIFO (needs CAP_SYS_NICE or systemd's CPUScheduling*)")
    sched_priority: int = Field(80, ge=1, le=99, description="SCHED_FIFO priority")
    cpu_affinity: list[int] | None = Field(None, description="pin the process to these CPUs (None = leave alone)")
    gc_freeze: bool = Field(True, description="gc.freeze() after start-up and no collection inside a stroke")
    lock_memory: bool = Field(False, description="mlockall() after start-up (needs LimitMEMLOCK)")
    switch_interval_s: float = Field(
        0.0005, ge=1e-5, le=0.05, description="sys.setswitchinterval: bounds how long the writer thread holds the GIL"
    )

    @model_validator(mode="after")
    def _auto_needs_a_probe(self) -> LoopConfig:
        if self.rate_hz == "auto" and self.link_probe_exchanges < 10:
            raise ValueError("rate_hz = 'auto' needs link_probe_exchanges >= 10 (the rate comes from them)")
        return self

    @property
    def nominal_rate_hz(self) -> float:
        """The rate until the link is measured: ``rate_hz``, or ``rate_max_hz`` for 'auto'."""
        return self.rate_max_hz if self.rate_hz == "auto" else self.rate_hz

    @property
    def period_s(self) -> float:
        """``1 / nominal_rate_hz``."""
        return 1.0 / self.nominal_rate_hz


class LoggingConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    format: Literal["auto", "json", "console"] = Field("auto", description="json under systemd, console on a tty")
    level: Literal["debug", "info", "warning", "error"] = Field("info", description="minimum level")


class PressConfig(BaseModel):
    """The whole runtime config (``config/press.toml``)."""

    model_config = ConfigDict(extra="forbid")

    plc: PlcConfig = Field(default_factory=PlcConfig)
    loop: LoopConfig = Field(default_factory=LoopConfig)
    stages: StageConfig = Field(default_factory=StageConfig)
    profile: ProfileConfig = Field(default_factory=ProfileConfig)
    estimator: EstimatorConfig = Field(default_factory=EstimatorConfig)
    control: PhasedPidConfig = Field(default_factory=PhasedPidConfig)
    bl_controller: Literal["pid", "fuzzy"] = Field(
        "pid", description="controller for BL: the phased PID's BL gains, or the fuzzy-adaptive PID"
    )
    fuzzy: FuzzyConfig = Field(default_factory=FuzzyConfig)
    learning: LearningConfig = Field(
        default_factory=LearningConfig, description="stroke-to-stroke learning of a position-indexed feed-forward"
    )
    supervision: SupervisionConfig = Field(default_factory=SupervisionConfig)
    telemetry: TelemetryConfig = Field(default_factory=TelemetryConfig)
    logging: LoggingConfig = Field(default_factory=LoggingConfig)
    tuning: TuningConfig = Field(
        default_factory=TuningConfig, description="fbpress tune: GA bounds and cost (the runtime does not read it)"
    )
    opcua: OpcUaConfig = Field(
        default_factory=OpcUaConfig,
        description="fbpress opcua: the OPC UA server, and the loop's feed to it (the loop reads feed and channel)",
    )
    metrics: MetricsConfig = Field(
        default_factory=MetricsConfig, description="fbpress opcua: Prometheus metrics (the runtime does not read it)"
    )

    @model_validator(mode="after")
    def _sections_agree(self) -> PressConfig:
        check_against_stages(self.profile, self.stages)
        return self


class ConfigError(ValueError):
    """A config file that cannot be used; ``errors`` lists ``FILE: key: reason`` lines."""

    def __init__(self, errors: list[str]) -> None:
        self.errors = errors
        super().__init__("\n".join(errors))


def _lines(exc: TomlError) -> list[str]:
    """The loader's problems as ConfigError lines."""
    if isinstance(exc, TomlFileError):
        # check-config has always said "FILE: cannot read: ..." and "FILE: TOML syntax: ..."
        return [exc.describe("TOML syntax" if exc.kind == "syntax" else None)]
    return [str(p) for p in exc.problems]


def parse_config(data: dict, source: str = "<config>") -> PressConfig:
    """Validate an already-parsed TOML document.

    A file states only what differs from the defaults: each table it gives is
    laid over that table's *documented* default (so ``[control.FA.gains]``
    alone keeps FA's ±2500 rpm limits, not a bare PidConfig's), and unknown
    keys are still refused.

    Parameters
    ----------
    data : dict
        The document.
    source : str
        Its file name, for error messages.

    Returns
    -------
    PressConfig

    Raises
    ------
    ConfigError
        Every schema violation, each as ``source: dotted.key: reason``.
    """
    if not isinstance(data, dict):
        raise ConfigError([f"{source}: {ROOT_KEY}: a TOML table is required"])
    merged = merge_toml([(source, data)], base=PressConfig().model_dump())
    try:
        return validate_toml(PressConfig, merged)
    except TomlError as exc:
        raise ConfigError(_lines(exc)) from None


def load_config(path: str | Path | None = None) -> PressConfig:
    """Load and validate a config file; ``None`` gives the built-in defaults.

    Parameters
    ----------
    path : str or Path, optional
        The TOML file.

    Returns
    -------
    PressConfig

    Raises
    ------
    ConfigError
        Unreadable file, invalid UTF-8 (with the byte offset), TOML syntax
        error (with line and column) or any schema violation — all of them,
        each with file, key and reason.
    """
    if path is None:
        return PressConfig()
    try:
        data = read_toml(path)
    except TomlFileError as exc:
        raise ConfigError(_lines(exc)) from None
    return parse_config(data, str(Path(path)))


RUNTIME_PRESETS = ("s7-1200",)
"""The runtime settings shipped with the package (``runtime/presets/NAME.toml``, partial TOML over the defaults)."""


def preset_path(name: str) -> Path:
    """The file of a shipped runtime preset (:data:`RUNTIME_PRESETS`), for :func:`load_config` or to copy.

    Raises
    ------
    ConfigError
        ``name`` is not a shipped preset (the message lists them).
    """
    if name not in RUNTIME_PRESETS:
        raise ConfigError([f"runtime preset {name!r}: not one of {', '.join(RUNTIME_PRESETS)}"])
    return Path(__file__).resolve().parent / "presets" / f"{name}.toml"


def config_digest(config: PressConfig) -> bytes:
    """SHA-256 of the config's canonical JSON (every key, defaults included): which config a service runs.

    Comments, key order and defaults written out or left implicit do not change it;
    ``fbpress check-config FILE`` prints it.
    """
    import hashlib
    import json

    return hashlib.sha256(json.dumps(config.model_dump(mode="json"), sort_keys=True).encode()).digest()


def _toml_value(v):
    from enum import Enum

    if isinstance(v, Path):
        return str(v)
    if isinstance(v, Enum):
        return v.value
    if isinstance(v, tuple):
        return [_toml_value(x) for x in v]
    if isinstance(v, list):
        return [_toml_value(x) for x in v]
    if isinstance(v, float):
        return float(f"{v:.12g}")  # 1914.9999999999998 -> 1915.0 in the written file
    return v


def _is_table_list(annotation) -> bool:
    from typing import get_args, get_origin

    args = get_args(annotation)
    return get_origin(annotation) is list and len(args) == 1 and isinstance(args[0], type) and issubclass(
        args[0], BaseModel
    )


def _emit(model: BaseModel, doc, path: list[str]) -> None:
    import tomlkit

    scalars, tables = [], []
    for name, info in type(model).model_fields.items():
        value = getattr(model, name)
        (tables if isinstance(value, BaseModel) else scalars).append((name, info, value))
    target = doc
    for name, info, value in scalars:
        desc = (info.description or "").strip()
        if value is None:
            target.add(tomlkit.comment(f"{name} = (unset)  # {desc}" if desc else f"{name} = (unset)"))
            continue
        if value == [] and _is_table_list(info.annotation):
            # an empty array of tables: written as a comment, so that [[section.name]] tables can be added below
            hint = f"none; add [[{'.'.join([*path, name])}]] tables"
            target.add(tomlkit.comment(f"{name}: {hint}  # {desc}" if desc else f"{name}: {hint}"))
            continue
        if isinstance(value, list) and value and isinstance(value[0], BaseModel):
            aot = tomlkit.aot()
            for item in value:
                t = tomlkit.table()
                _emit(item, t, [*path, name])
                aot.append(t)
            target.add(name, aot)
            continue
        item = tomlkit.item(_toml_value(value))
        if desc:
            item.comment(desc)
        target.add(name, item)
    for name, info, value in tables:
        t = tomlkit.table()
        if info.description:
            t.add(tomlkit.comment(info.description))
        _emit(value, t, [*path, name])
        target.add(name, t)


def defaults_toml(config: PressConfig | None = None) -> str:
    """The config (default: the built-in defaults) as a commented TOML document.

    ``config/press.toml`` is this output; a test keeps the two identical in content.
    """
    import tomlkit

    doc = tomlkit.document()
    doc.add(tomlkit.comment("fbpress runtime config. Every key is optional; shown values are the defaults."))
    doc.add(tomlkit.comment("Validate with: fbpress check-config FILE. Units are SI unless the key names another."))
    _emit(config or PressConfig(), doc, [])
    return tomlkit.dumps(doc)
