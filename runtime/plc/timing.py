"""How long a PLC takes to answer an S7 read or write: the schema of a timing file, and the presets.

A real S7-1200 serves PUT/GET requests in the communication share of its cycle, so an answer
takes milliseconds and comes late and in bursts; the soft-PLC answers on loopback in a fraction
of a millisecond.  A *timing* says how a PLC answers, in one of three kinds: ``ideal`` (at once),
``scan`` (served in the communication slots of a modelled scan: the figures of a CPU) or
``empirical`` (round trips measured on a real PLC by ``fbpress probe``, as quantiles).  It is part
of the PC/PLC contract: the runtime's ``fbpress probe`` writes such files, the soft-PLC replays them
(``fbpress sim serve --s7-timing``, ``fbpress bench --s7-timing``).  ``config/s7-timing.toml``
spells out the built-in presets with their sources.  The model that turns a timing into answer
times is the soft-PLC's (``hil_sim/s7timing.py``); reference: docs/s7.md ("Answer timing").
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from fbpress.runtime.clock import Clock
from fbpress.runtime.plc.layout import PlcToPc, decode_plc_to_pc
from fbpress.runtime.plc.link import Link, LinkTimeoutError
from fbpress.runtime.tomlfile import KeyedError, load_toml

__all__ = [
    "BUILTIN_PRESETS",
    "QUANTILE_PROBABILITIES",
    "AutoModeError",
    "EmpiricalTiming",
    "IdealTiming",
    "ProbeInfo",
    "ProbeResult",
    "RoundTrips",
    "S7Timing",
    "S7TimingFile",
    "ScanTiming",
    "dump_timing_file",
    "empirical_from_samples",
    "load_timing_file",
    "measure_round_trips",
    "quantiles",
    "resolve_timing",
]

PRESET_NAME = re.compile(r"^[a-z0-9][a-z0-9._-]*$")

QUANTILE_PROBABILITIES: tuple[float, ...] = (
    0.0, 0.01, 0.02, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.98, 0.99, 0.995, 0.999, 1.0,
)
"""Probabilities at which ``fbpress probe`` records round-trip quantiles (dense in the tail, where it matters)."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class IdealTiming(_Strict):
    """Answers at once: the soft-PLC as it is on loopback (≈ 0.1–0.4 ms, the host's own cost)."""

    kind: Literal["ideal"] = "ideal"
    description: str = Field("", description="one line for reports")


class ScanTiming(_Strict):
    """Requests served in the communication slots of a modelled scan.

    Every scan lasts ``scan_s``: first the program's share, then a communication slot of
    ``comm_share · scan_s``.  Requests from all connections are served one after the other (FIFO)
    in slot time only, each needing ``read_service_s`` or ``write_service_s`` of it (a request that
    does not fit in what is left of a slot goes on in the next one); the PLC reads or applies the data
    when its service ends, and the answer reaches the client an exponentially distributed time of
    mean ``jitter_s`` later.  With probability ``stall_probability`` a scan's program share is longer
    by a time drawn uniformly from ``stall_min_s``–``stall_max_s`` (a rare long stall: its slot comes
    that much later).
    """

    kind: Literal["scan"] = "scan"
    description: str = Field("", description="one line for reports")
    scan_s: float = Field(gt=0.0, le=1.0, description="period of the communication slots (a scan or a time slice), s")
    comm_share: float = Field(gt=0.0, le=1.0, description="share of each scan that is a communication slot")
    read_service_s: float = Field(ge=0.0, le=1.0, description="slot time one READ VAR request needs, s")
    write_service_s: float = Field(ge=0.0, le=1.0, description="slot time one WRITE VAR request needs, s")
    jitter_s: float = Field(0.0, ge=0.0, le=1.0, description="mean of the exponential delay added to each answer, s")
    stall_probability: float = Field(0.0, ge=0.0, le=1.0, description="probability that a scan stalls")
    stall_min_s: float = Field(0.0, ge=0.0, le=10.0, description="shortest stall, s")
    stall_max_s: float = Field(0.0, ge=0.0, le=10.0, description="longest stall, s")

    @model_validator(mode="after")
    def _stalls_ordered(self) -> ScanTiming:
        if self.stall_min_s > self.stall_max_s:
            raise ValueError("stall_min_s must not exceed stall_max_s")
        return self


class RoundTrips(_Strict):
    """An empirical distribution of round trips: quantiles ``rtt_s`` at probabilities ``p``.

    Replayed by inverse transform sampling, linear between the quantiles, so a replay has the
    recorded quantiles (median, p99, ...) and never answers outside ``rtt_s[0]``–``rtt_s[-1]``.
    """

    p: list[float] = Field(min_length=2, description="probabilities, increasing from 0 to 1")
    rtt_s: list[float] = Field(min_length=2, description="round trip at each probability, s (non-decreasing)")
    n: int = Field(0, ge=0, description="samples measured (0: not measured, e.g. written by hand)")

    @model_validator(mode="after")
    def _monotone(self) -> RoundTrips:
        if len(self.p) != len(self.rtt_s):
            raise ValueError(f"p and rtt_s must have the same length ({len(self.p)} and {len(self.rtt_s)})")
        if self.p[0] != 0.0 or self.p[-1] != 1.0 or any(b <= a for a, b in zip(self.p, self.p[1:], strict=False)):
            raise ValueError("p must increase strictly from 0 to 1")
        if any(not math.isfinite(x) or x < 0.0 for x in self.rtt_s):
            raise ValueError("rtt_s must be finite and non-negative")
        if any(b < a for a, b in zip(self.rtt_s, self.rtt_s[1:], strict=False)):
            raise ValueError("rtt_s must not decrease")
        return self

    def quantile(self, q: float) -> float:
        """The round trip at probability ``q``, linear between the recorded quantiles.

        Parameters
        ----------
        q : float
            Probability, 0..1 (clipped).

        Returns
        -------
        float
            Round trip, s.
        """
        p, x = self.p, self.rtt_s
        if q <= 0.0:
            return x[0]
        if q >= 1.0:
            return x[-1]
        i = next(k for k in range(1, len(p)) if p[k] >= q)
        f = (q - p[i - 1]) / (p[i] - p[i - 1])
        return x[i - 1] + f * (x[i] - x[i - 1])


class ProbeInfo(_Strict):
    """Where and how an empirical timing was measured (written by ``fbpress probe``)."""

    host: str = ""
    port: int = Field(102, ge=1, le=65535)
    measured_at: str = Field("", description="ISO 8601 time of the measurement")
    seconds: float = Field(0.0, ge=0.0, description="length of the measurement, s")
    rate_hz: float = Field(0.0, ge=0.0, description="exchanges per second attempted (one read [+ one write] each)")
    timeouts: int = Field(0, ge=0, description="requests not answered within the probe's time-out")


class EmpiricalTiming(_Strict):
    """Round trips measured on a real PLC (``fbpress probe``), replayed request by request.

    Each request's round trip is drawn independently from its distribution (``write`` absent:
    writes are replayed with the ``read`` distribution); the PLC reads or applies the data at the
    end of the round trip.  What a replay keeps: the distribution of each kind.  What it loses: the
    order (a measured burst is replayed as scattered late answers).
    """

    kind: Literal["empirical"] = "empirical"
    description: str = Field("", description="one line for reports")
    read: RoundTrips
    write: RoundTrips | None = None
    measured: ProbeInfo | None = None


S7Timing = IdealTiming | ScanTiming | EmpiricalTiming
"""One timing: :class:`IdealTiming`, :class:`ScanTiming` or :class:`EmpiricalTiming` (by ``kind``)."""

_KINDS: dict[str, type[BaseModel]] = {"ideal": IdealTiming, "scan": ScanTiming, "empirical": EmpiricalTiming}


def _problems(name: str, model: type[BaseModel], exc: ValidationError) -> list[tuple[str, str]]:
    """A preset's validation errors as ``(dotted key from the file's root, reason)``."""
    out: list[tuple[str, str]] = []
    for e in exc.errors(include_url=False):
        loc = [str(p) for p in e["loc"]]
        key = ".".join(["presets", name, *loc])
        if e["type"] == "extra_forbidden":
            fields = list(model.model_fields) if len(loc) == 1 else []
            close = difflib.get_close_matches(loc[-1], fields, n=1)
            reason = "unknown key" + (f" (did you mean {close[0]!r}?)" if close else "")
        else:
            reason = e["msg"].removeprefix("Value error, ")
            if "input" in e and not isinstance(e["input"], dict | list):
                reason += f" (got {e['input']!r})"
        out.append((key, reason))
    return out


class S7TimingFile(_Strict):
    """A timing file: named timings under ``[presets.NAME]``, each with its ``kind``.

    The bundled presets (``config/s7-timing.toml``) and what ``fbpress probe`` writes are both
    such files.
    """

    presets: dict[str, S7Timing] = Field(min_length=1)

    @model_validator(mode="before")
    @classmethod
    def _by_kind(cls, data: Any) -> Any:
        # Validate each preset as the model its ``kind`` names, so that an error names the key as it is
        # written in the file (``presets.NAME.scan_s``), not a union branch.
        if not isinstance(data, dict) or not isinstance(data.get("presets"), dict):
            return data
        problems: list[tuple[str, str]] = []
        presets: dict[str, Any] = {}
        for name, entry in data["presets"].items():
            if not PRESET_NAME.match(str(name)):
                problems.append((f"presets.{name}", "a preset name is lower case letters, digits, '.', '_', '-'"))
                continue
            if not isinstance(entry, dict):
                problems.append((f"presets.{name}", "must be a table"))
                continue
            kind = entry.get("kind")
            model = _KINDS.get(kind) if isinstance(kind, str) else None
            if model is None:
                problems.append((f"presets.{name}.kind", f"must be one of {', '.join(_KINDS)} (got {kind!r})"))
                continue
            try:
                presets[name] = model.model_validate(entry)
            except ValidationError as exc:
                problems.extend(_problems(name, model, exc))
        if problems:
            raise KeyedError(problems)
        return {**data, "presets": presets}


BUILTIN_PRESETS: dict[str, S7Timing] = {
    "ideal": IdealTiming(description="answers at once (the soft-PLC on loopback, as before timing was modelled)"),
    "s7-1200": ScanTiming(
        description="S7-1200: 20 % communication load of a 5 ms cycle; ≈ 5 ms per request, p99 ≈ 9 ms, rare stalls",
        scan_s=0.005,
        comm_share=0.2,
        read_service_s=0.0009,
        write_service_s=0.0009,
        jitter_s=0.001,
        stall_probability=0.0001,
        stall_min_s=0.02,
        stall_max_s=0.06,
    ),
    "s7-1500": ScanTiming(
        description="S7-1500: 50 % of each 1 ms time slice for communication, ≈ 1 ms per request",
        scan_s=0.001,
        comm_share=0.5,
        read_service_s=0.0003,
        write_service_s=0.0003,
        jitter_s=0.0001,
        stall_probability=0.0,
        stall_min_s=0.0,
        stall_max_s=0.0,
    ),
}
"""The presets by name; ``config/s7-timing.toml`` spells out the same figures with their sources."""
# a crowded communication share: the s7-1200's figures, its stalls 30 times as often
BUILTIN_PRESETS["s7-1200-busy"] = BUILTIN_PRESETS["s7-1200"].model_copy(
    update={
        "description": "S7-1200 with a crowded communication share: as s7-1200, with a 20-60 ms stall every ≈ 1.7 s",
        "stall_probability": 0.003,
    }
)


def load_timing_file(path: str | Path) -> S7TimingFile:
    """Read and validate a timing file.

    Parameters
    ----------
    path : str or Path
        A TOML file with ``[presets.NAME]`` tables (``config/s7-timing.toml``, or written by
        ``fbpress probe``).

    Returns
    -------
    S7TimingFile

    Raises
    ------
    fbpress.runtime.tomlfile.TomlError
        Every problem as ``FILE: key: reason`` (a :class:`~fbpress.runtime.tomlfile.TomlFileError`
        when the file cannot be read or parsed).
    """
    return load_toml(S7TimingFile, [path], show_input=True)


def resolve_timing(spec: str) -> tuple[str, S7Timing]:
    """The timing a ``--s7-timing`` argument names.

    Parameters
    ----------
    spec : str
        A built-in preset (``ideal``, ``s7-1200``, ``s7-1500``); or ``FILE`` (a timing file with
        exactly one preset, e.g. one written by ``fbpress probe``); or ``FILE:NAME`` (one preset of
        a file with several, e.g. ``config/s7-timing.toml:s7-1200``).

    Returns
    -------
    label : str
        What to call it in reports: the preset's name, or ``FILE:NAME``.
    timing : S7Timing

    Raises
    ------
    ValueError
        An unknown preset, a file with several presets and no ``:NAME``, a name the file does not
        hold; :class:`~fbpress.runtime.tomlfile.TomlError` (a ``ValueError``) for a bad file.
    """
    if spec in BUILTIN_PRESETS:
        return spec, BUILTIN_PRESETS[spec]
    path, name = spec, None
    if not Path(spec).exists() and ":" in spec:
        path, _, name = spec.rpartition(":")
    if not Path(path).exists():
        known = ", ".join(BUILTIN_PRESETS)
        raise ValueError(f"--s7-timing {spec}: neither a preset ({known}) nor a timing file")
    doc = load_timing_file(path)
    if name is None:
        if len(doc.presets) != 1:
            raise ValueError(f"{path}: holds the presets {', '.join(doc.presets)}: choose one with {path}:NAME")
        name = next(iter(doc.presets))
        return f"{path}:{name}", doc.presets[name]
    if name not in doc.presets:
        raise ValueError(f"{path}: presets: no preset {name!r} (the file holds {', '.join(doc.presets)})")
    return f"{path}:{name}", doc.presets[name]


def quantiles(samples: Sequence[float], probabilities: Sequence[float]) -> list[float]:
    """Sample quantiles, linear between order statistics (numpy's default method)."""
    xs = sorted(float(x) for x in samples)
    n = len(xs)
    out = []
    for q in probabilities:
        h = (n - 1) * q
        lo = math.floor(h)
        hi = min(lo + 1, n - 1)
        out.append(xs[lo] + (h - lo) * (xs[hi] - xs[lo]))
    return out


def empirical_from_samples(
    read_s: Sequence[float],
    write_s: Sequence[float] = (),
    *,
    info: ProbeInfo | None = None,
    description: str = "",
    probabilities: Sequence[float] = QUANTILE_PROBABILITIES,
) -> EmpiricalTiming:
    """An empirical timing from measured round trips.

    Parameters
    ----------
    read_s, write_s : sequence of float
        Round trips of reads and writes, s (``write_s`` empty: no writes measured).
    info : ProbeInfo, optional
        Where and how they were measured.
    description : str
        One line for reports.
    probabilities : sequence of float
        Where to take the quantiles (from 0 to 1).

    Returns
    -------
    EmpiricalTiming

    Raises
    ------
    ValueError
        Fewer than two reads.
    """
    if len(read_s) < 2:
        raise ValueError(f"at least two read round trips are needed, got {len(read_s)}")

    def trips(xs: Sequence[float]) -> RoundTrips:
        # 0.1 µs is far below anything a PLC or a socket resolves; it keeps the file readable
        return RoundTrips(p=list(probabilities), rtt_s=[round(x, 7) for x in quantiles(xs, probabilities)], n=len(xs))

    return EmpiricalTiming(
        description=description,
        read=trips(read_s),
        write=trips(write_s) if len(write_s) >= 2 else None,
        measured=info,
    )


def dump_timing_file(name: str, timing: S7Timing, header: str = "") -> str:
    """A timing file holding one preset, as TOML text (loads back with :func:`load_timing_file`).

    Parameters
    ----------
    name : str
        The preset's name.
    timing : S7Timing
    header : str
        Comment lines to put first (without ``#``).

    Returns
    -------
    str
    """
    import tomlkit

    if not PRESET_NAME.match(name):
        raise ValueError(f"preset name {name!r}: lower case letters, digits, '.', '_', '-'")
    doc = tomlkit.document()
    for line in header.splitlines():
        doc.add(tomlkit.comment(line))
    body = timing.model_dump(mode="json", exclude_none=True)
    doc.add("presets", {name: body})
    return tomlkit.dumps(doc)


# --------------------------------------------------------------------------
# measuring (fbpress probe)
# --------------------------------------------------------------------------


class AutoModeError(RuntimeError):
    """The PLC reports ``auto_mode``: the probe writes nothing to a press that may be producing."""


@dataclass
class ProbeResult:
    """What :func:`measure_round_trips` measured.

    Attributes
    ----------
    read_s, write_s : list of float
        Round trip of each read and write, s (a request that timed out counts as the time-out).
    exchanges : int
        Cycles run (one read, and one write while writing).
    timeouts : int
        Requests that timed out (each followed by a reconnect).
    seconds : float
        Length of the measurement on the clock, s.
    writes_stopped_at_s : float or None
        When the PLC began to report ``auto_mode`` and writing stopped (None: it never did).
    """

    read_s: list[float] = field(default_factory=list)
    write_s: list[float] = field(default_factory=list)
    exchanges: int = 0
    timeouts: int = 0
    seconds: float = 0.0
    writes_stopped_at_s: float | None = None


def measure_round_trips(
    link: Link,
    clock: Clock,
    *,
    seconds: float,
    rate_hz: float,
    write_data: bytes | None = None,
    timeout_s: float | None = None,
    on_exchange: Callable[[ProbeResult], None] | None = None,
) -> ProbeResult:
    """Time one read of ``plc_to_pc`` (and one write of ``pc_to_plc``) per cycle, as the loop does.

    Each cycle starts at its deadline (``1/rate_hz`` after the one before) or at once when the
    exchange before it ran late (no catch-up burst), times the read, then the write, on ``clock``.
    The write writes ``write_data`` unchanged every time, so that the PLC sees no change; it stops
    for good the first time a read reports ``auto_mode``.  A request that times out counts as
    ``timeout_s`` and the link is reconnected.

    Parameters
    ----------
    link : Link
        Connected.
    clock : Clock
        The wall clock on a PLC; the simulated one in lockstep.
    seconds : float
        How long to measure, s.
    rate_hz : float
        Cycles per second attempted (the loop's rate: the PLC sees the request pattern it will see).
    write_data : bytes, optional
        The ``pc_to_plc`` block to write back (None: reads only).
    timeout_s : float, optional
        What a timed-out request counts as (default: the link's ``io_timeout_s``).
    on_exchange : callable, optional
        Called after each cycle with the result so far (progress).

    Returns
    -------
    ProbeResult

    Raises
    ------
    AutoModeError
        ``write_data`` was given and the first read reports ``auto_mode`` (nothing was written).
    fbpress.runtime.plc.link.LinkError
        The link failed otherwise, or could not be reconnected after a time-out.
    """
    if rate_hz <= 0 or seconds <= 0:
        raise ValueError("seconds and rate_hz must be positive")
    tmo = timeout_s if timeout_s is not None else float(getattr(link, "io_timeout_s", 0.0))
    period = 1.0 / rate_hz
    report = PlcToPc()
    res = ProbeResult()
    if write_data is not None:
        decode_plc_to_pc(link.read_block(), report)
        if report.auto_mode:
            raise AutoModeError("the PLC reports auto_mode: no write was made")
    t_start = deadline = clock.now()
    t_end = t_start + seconds
    while clock.now() < t_end:
        t0 = clock.now()
        try:
            data = link.read_block()
        except LinkTimeoutError:
            res.read_s.append(tmo)
            res.timeouts += 1
            link.connect()
        else:
            res.read_s.append(clock.now() - t0)
            decode_plc_to_pc(data, report)
            if report.auto_mode and write_data is not None:
                write_data = None
                res.writes_stopped_at_s = clock.now() - t_start
            if write_data is not None:
                t0 = clock.now()
                try:
                    link.write_block(write_data)
                except LinkTimeoutError:
                    res.write_s.append(tmo)
                    res.timeouts += 1
                    link.connect()
                else:
                    res.write_s.append(clock.now() - t0)
        res.exchanges += 1
        if on_exchange is not None:
            on_exchange(res)
        deadline += period
        now = clock.now()
        if deadline < now:
            deadline = now  # late: the next cycle at once, never a burst of catch-up cycles
        else:
            clock.sleep_until(deadline)
    res.seconds = clock.now() - t_start
    return res
