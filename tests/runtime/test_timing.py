"""S7 timing files: the presets file is the built-in presets, errors name file and key, the probe's loop.

The probe's measuring loop runs here on a scripted link and clock (no soft-PLC): it must pace
one read (+ one write) per cycle as the control loop does, count a time-out as the time-out,
refuse to write to a PLC in auto mode and stop writing the moment the PLC goes into it.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from fbpress.runtime.plc.layout import PLC_TO_PC, PlcToPc, encode_plc_to_pc
from fbpress.runtime.plc.link import LinkTimeoutError
from fbpress.runtime.plc.timing import (
    BUILTIN_PRESETS,
    QUANTILE_PROBABILITIES,
    AutoModeError,
    EmpiricalTiming,
    IdealTiming,
    RoundTrips,
    ScanTiming,
    dump_timing_file,
    empirical_from_samples,
    load_timing_file,
    measure_round_trips,
    resolve_timing,
)
from fbpress.runtime.tomlfile import TomlError

ROOT = Path(__file__).resolve().parents[2]
PRESETS_FILE = ROOT / "config" / "s7-timing.toml"


def test_the_presets_file_is_the_builtin_presets():
    assert load_timing_file(PRESETS_FILE).presets == BUILTIN_PRESETS
    assert set(BUILTIN_PRESETS) == {"ideal", "s7-1200", "s7-1200-busy", "s7-1500"}


def test_every_preset_cites_its_sources_in_the_file():
    text = PRESETS_FILE.read_text()
    for name in ("s7-1200", "s7-1200-busy", "s7-1500"):
        block = text.split(f"[presets.{name}]", 1)[1].split("[presets.", 1)[0]
        assert "# Sources:" in block, name
    assert "github.com/gijzelaerr/python-snap7/issues/198" in text
    assert "A5E03461504" in text  # the S7-1500 function manual


def _write(tmp_path: Path, text: str, name: str = "t.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_errors_name_the_file_and_the_key_as_written(tmp_path):
    p = _write(
        tmp_path,
        '[presets.plc]\nkind = "scan"\nscan_s = -1\ncomm_shar = 0.2\nread_service_s = 0.001\nwrite_service_s = 0.001\n',
    )
    with pytest.raises(TomlError) as err:
        load_timing_file(p)
    lines = str(err.value).splitlines()
    assert f"{p}: presets.plc.scan_s: Input should be greater than 0 (got -1)" in lines
    assert f"{p}: presets.plc.comm_shar: unknown key (did you mean 'comm_share'?)" in lines
    assert f"{p}: presets.plc.comm_share: Field required" in lines


@pytest.mark.parametrize(
    ("body", "key", "reason"),
    [
        ('kind = "fast"', "presets.x.kind", "must be one of ideal, scan, empirical"),
        ('kind = "empirical"\nread = {p = [0.0, 0.5, 0.4, 1.0], rtt_s = [1, 2, 3, 4]}', "presets.x.read", "increase"),
        (
            'kind = "scan"\nscan_s = 0.005\ncomm_share = 0.2\nread_service_s = 0.001\nwrite_service_s = 0.001\n'
            "stall_min_s = 0.05\nstall_max_s = 0.02",
            "presets.x",
            "stall_min_s must not exceed stall_max_s",
        ),
    ],
)
def test_bad_presets_are_refused_with_their_key(tmp_path, body, key, reason):
    p = _write(tmp_path, f"[presets.x]\n{body}\n")
    with pytest.raises(TomlError) as err:
        load_timing_file(p)
    assert any(pr.key == key and reason in pr.reason and pr.file == str(p) for pr in err.value.problems), err.value


def test_an_empty_file_and_a_bad_name_are_refused(tmp_path):
    with pytest.raises(TomlError, match="presets"):
        load_timing_file(_write(tmp_path, ""))
    with pytest.raises(TomlError, match="lower case"):
        load_timing_file(_write(tmp_path, '[presets.S7]\nkind = "ideal"\n'))


def test_resolve_a_preset_a_file_and_a_file_entry(tmp_path):
    assert resolve_timing("s7-1200") == ("s7-1200", BUILTIN_PRESETS["s7-1200"])
    one = _write(tmp_path, '[presets.mine]\nkind = "ideal"\n', "one.toml")
    assert resolve_timing(str(one)) == (f"{one}:mine", IdealTiming())
    assert resolve_timing(f"{PRESETS_FILE}:s7-1500") == (f"{PRESETS_FILE}:s7-1500", BUILTIN_PRESETS["s7-1500"])
    with pytest.raises(ValueError, match="choose one with"):
        resolve_timing(str(PRESETS_FILE))
    with pytest.raises(ValueError, match="no preset 'fast'"):
        resolve_timing(f"{PRESETS_FILE}:fast")
    with pytest.raises(ValueError, match="neither a preset"):
        resolve_timing("s7-300")


def test_empirical_quantiles_round_trip_through_a_file(tmp_path):
    reads = [0.001 * (i % 100) + 0.004 for i in range(1000)]  # 4..103 ms, uniform
    writes = [0.002] * 50
    timing = empirical_from_samples(reads, writes, description="test")
    p = _write(tmp_path, dump_timing_file("measured", timing, "a header\nsecond line"), "probe.toml")
    assert p.read_text().startswith("# a header\n# second line\n")
    label, back = resolve_timing(str(p))
    assert label == f"{p}:measured" and isinstance(back, EmpiricalTiming)
    assert back.read.p == list(QUANTILE_PROBABILITIES) and back.read.n == 1000 and back.write.n == 50
    assert back.read.quantile(0.5) == pytest.approx(0.0535, abs=1e-6)  # the sample median
    assert back.read.quantile(0.0) == pytest.approx(0.004) and back.read.quantile(1.0) == pytest.approx(0.103)
    assert back.write.quantile(0.99) == pytest.approx(0.002)
    assert empirical_from_samples(reads).write is None


def test_quantile_interpolates_between_the_recorded_points():
    rt = RoundTrips(p=[0.0, 0.5, 1.0], rtt_s=[0.001, 0.003, 0.011])
    assert rt.quantile(0.25) == pytest.approx(0.002)
    assert rt.quantile(0.75) == pytest.approx(0.007)


def test_scan_timing_describes_its_figures():
    s = BUILTIN_PRESETS["s7-1200"]
    assert isinstance(s, ScanTiming)
    # the communication slot of a scan holds at least one request (else nothing would ever be answered)
    assert s.comm_share * s.scan_s >= max(s.read_service_s, s.write_service_s)


# --------------------------------------------------------------------------
# the probe's loop on a scripted link and clock
# --------------------------------------------------------------------------


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0
        self.sleeps: list[float] = []

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float) -> None:
        self.sleeps.append(t)
        self.t = max(self.t, t)


class _Link:
    """Reads take ``read_s``, writes ``write_s``; auto_mode from ``auto_at_read`` on; scripted time-outs."""

    io_timeout_s = 0.02

    def __init__(self, clock, read_s, write_s, auto_at_read=None, timeout_reads=()):
        self.clock, self.read_s, self.write_s = clock, read_s, write_s
        self.auto_at_read, self.timeout_reads = auto_at_read, set(timeout_reads)
        self.reads = self.writes = self.connects = 0
        self.written: list[bytes] = []
        self.connected = True

    def connect(self):
        self.connects += 1

    def close(self):
        pass

    def read_block(self):
        self.reads += 1
        if self.reads in self.timeout_reads:
            self.clock.t += self.io_timeout_s
            raise LinkTimeoutError("scripted")
        self.clock.t += self.read_s
        rep = PlcToPc(auto_mode=self.auto_at_read is not None and self.reads >= self.auto_at_read)
        buf = bytearray(PLC_TO_PC.size)
        encode_plc_to_pc(rep, buf)
        return bytes(buf)

    def write_block(self, data):
        self.writes += 1
        self.written.append(bytes(data))
        self.clock.t += self.write_s


def test_the_probe_paces_one_read_and_one_write_per_cycle():
    clock = _Clock()
    link = _Link(clock, 0.0004, 0.0003)
    res = measure_round_trips(link, clock, seconds=1.0, rate_hz=500, write_data=b"\x07" * 20)
    assert res.read_s[1:] == pytest.approx([0.0004] * (len(res.read_s) - 1))
    assert res.write_s == pytest.approx([0.0003] * len(res.write_s))
    assert res.exchanges == len(res.write_s) == 500 and link.reads == 501  # + the auto_mode check first
    assert set(link.written) == {b"\x07" * 20}
    assert clock.sleeps[:3] == pytest.approx([0.0004 + 0.002 * k for k in (1, 2, 3)])  # absolute deadlines


def test_a_late_exchange_starts_the_next_at_once_without_a_burst():
    clock = _Clock()
    link = _Link(clock, 0.005, 0.005)  # 10 ms per exchange at 500 Hz: always late
    res = measure_round_trips(link, clock, seconds=1.0, rate_hz=500, write_data=bytes(20))
    assert clock.sleeps == [] and res.exchanges == pytest.approx(100, abs=1)
    assert res.seconds == pytest.approx(1.0, abs=0.011)


def test_a_time_out_counts_as_the_time_out_and_reconnects():
    clock = _Clock()
    link = _Link(clock, 0.001, 0.001, timeout_reads={5, 9})
    res = measure_round_trips(link, clock, seconds=0.1, rate_hz=100, timeout_s=1.0)
    assert res.timeouts == 2 and link.connects == 2
    assert sorted(res.read_s)[-2:] == [1.0, 1.0] and res.write_s == []


def test_the_probe_refuses_to_write_to_a_plc_in_auto_mode():
    clock = _Clock()
    link = _Link(clock, 0.001, 0.001, auto_at_read=1)
    with pytest.raises(AutoModeError):
        measure_round_trips(link, clock, seconds=1.0, rate_hz=100, write_data=bytes(20))
    assert link.writes == 0
    # reads only are fine on a press in auto
    res = measure_round_trips(link, clock, seconds=0.1, rate_hz=100)
    assert res.exchanges == pytest.approx(10, abs=1) and link.writes == 0


def test_writing_stops_the_moment_the_plc_reports_auto_mode():
    clock = _Clock()
    link = _Link(clock, 0.001, 0.001, auto_at_read=6)
    res = measure_round_trips(link, clock, seconds=0.2, rate_hz=100, write_data=bytes(20))
    assert link.writes == 4  # cycles on reads 2..5; the 6th read reports auto and nothing is written after it
    assert res.writes_stopped_at_s == pytest.approx(0.041, abs=1e-9)
    assert res.exchanges == len(res.read_s) == pytest.approx(20, abs=1) and len(res.write_s) == 4


def test_the_probe_refuses_nonsense():
    clock = _Clock()
    with pytest.raises(ValueError):
        measure_round_trips(_Link(clock, 0, 0), clock, seconds=0, rate_hz=500)
    with pytest.raises(ValueError):
        measure_round_trips(_Link(clock, 0, 0), clock, seconds=1, rate_hz=-1)
    assert math.isfinite(BUILTIN_PRESETS["s7-1200"].scan_s)
