"""The one config schema: defaults, config/press.toml, and errors that name file, key and reason."""

from __future__ import annotations

import math
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from fbpress.runtime.config import RUNTIME_PRESETS, ConfigError, PressConfig, defaults_toml, load_config, preset_path

ROOT = Path(__file__).resolve().parents[2]
FBPRESS = [sys.executable, "-m", "fbpress.runtime.cli"]


def _same(a, b, path="") -> list[str]:
    """Differences between two model dumps; floats equal to the 12 digits the file is written with."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = [f"{path}.{k}: only on one side" for k in a.keys() ^ b.keys()]
        for k in a.keys() & b.keys():
            out += _same(a[k], b[k], f"{path}.{k}")
        return out
    if isinstance(a, list | tuple) and isinstance(b, list | tuple) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in _same(x, y, f"{path}[{i}]")]
    if isinstance(a, float) and isinstance(b, float):
        return [] if math.isclose(a, b, rel_tol=1e-11, abs_tol=1e-300) else [f"{path}: {a} != {b}"]
    return [] if a == b else [f"{path}: {a!r} != {b!r}"]


def test_shipped_press_toml_is_the_defaults():
    assert _same(load_config(ROOT / "config" / "press.toml").model_dump(), PressConfig().model_dump()) == []


def test_every_preset_file_is_a_listed_preset():
    """runtime/presets holds the shipped presets and nothing else: a file not in RUNTIME_PRESETS is unreachable."""
    assert sorted(p.stem for p in (ROOT / "runtime" / "presets").glob("*.toml")) == sorted(RUNTIME_PRESETS)


def test_an_unknown_preset_is_refused_with_the_known_ones():
    with pytest.raises(ConfigError, match=r"'s7-300'.*s7-1200"):
        preset_path("s7-300")


@pytest.mark.parametrize("name", RUNTIME_PRESETS)
def test_shipped_presets_load_and_differ_from_the_defaults(name):
    """A preset is a valid partial config that changes something (else it would not be shipped)."""
    cfg = load_config(preset_path(name))
    assert _same(cfg.model_dump(), PressConfig().model_dump()) != []


def test_shipped_press_toml_is_the_generated_document():
    """config/press.toml is regenerated, not hand-edited: `python -c 'from fbpress.runtime.config import defaults_toml;
    print(defaults_toml(), end="")' > config/press.toml`."""
    assert (ROOT / "config" / "press.toml").read_text() == defaults_toml()


def test_defaults_document_round_trips():
    reloaded = PressConfig.model_validate(tomllib.loads(defaults_toml()))
    assert _same(reloaded.model_dump(), PressConfig().model_dump()) == []


def test_empty_file_is_the_defaults(tmp_path):
    f = tmp_path / "empty.toml"
    f.write_text("")
    assert load_config(f) == PressConfig()


def test_every_error_is_reported_with_file_and_key(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text(
        "[plc]\nport = 0\ncolour = 'blue'\n"
        "[loop]\nrate_hz = 5000\n"
        "[control.FA.gains]\nKp = -1\n"
    )
    with pytest.raises(ConfigError) as ei:
        load_config(f)
    errs = ei.value.errors
    assert any(e.startswith(f"{f}: plc.port:") for e in errs)
    assert any(e == f"{f}: plc.colour: unknown key" for e in errs)
    assert any(e.startswith(f"{f}: loop.rate_hz:") and "1000" in e for e in errs)
    assert any(e.startswith(f"{f}: control.FA.gains.Kp:") for e in errs)
    assert len(errs) == 4


def test_toml_syntax_error_names_line(tmp_path):
    f = tmp_path / "syntax.toml"
    f.write_text("[plc]\nport = = 3\n")
    with pytest.raises(ConfigError) as ei:
        load_config(f)
    assert ei.value.errors[0].startswith(f"{f}: TOML syntax:") and "line 2" in ei.value.errors[0]


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "nope.toml")


def test_cross_field_rule(tmp_path):
    f = tmp_path / "x.toml"
    f.write_text("[plc]\ndb_plc_to_pc = 11\ndb_pc_to_plc = 11\n")
    with pytest.raises(ConfigError, match=r"plc: .*different DBs"):
        load_config(f)


def test_check_config_command(tmp_path):
    ok = subprocess.run([*FBPRESS, "check-config", str(ROOT / "config" / "press.toml")], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text("[supervision]\nstale_cycles = 1\n[telemetry]\nkeep = 3\n")
    r = subprocess.run([*FBPRESS, "check-config", str(bad)], capture_output=True, text=True)
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert f"{bad}: supervision.stale_cycles: Input should be greater than or equal to 2" in lines
    assert f"{bad}: telemetry.keep: unknown key" in lines


def test_run_refuses_a_bad_config_before_touching_the_plc(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[loop]\nrate_hz = 'fast'\n")
    r = subprocess.run([*FBPRESS, "run", "--config", str(bad)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert f"{bad}: loop.rate_hz:" in r.stderr


def test_a_partial_table_keeps_the_documented_defaults_of_its_section(tmp_path):
    """Setting only FA's gains must not reset FA's output limits to a bare PidConfig's."""
    f = tmp_path / "site.toml"
    f.write_text("[control.FA.gains]\nKp = 1000.0\n")
    cfg = load_config(f)
    default = PressConfig().control.FA
    assert cfg.control.FA.gains.Kp == 1000.0
    assert cfg.control.FA.gains.Ki == default.gains.Ki
    assert (cfg.control.FA.output_min, cfg.control.FA.output_max) == (default.output_min, default.output_max)
    assert cfg.control.FA.slew_per_s == default.slew_per_s
    assert cfg.control.BL == PressConfig().control.BL
