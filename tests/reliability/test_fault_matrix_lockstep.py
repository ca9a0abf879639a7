"""The fault matrix in lockstep: every case on the soft-PLC, simulated clock, deterministic.

Each case runs once (see ``conftest.matrix_result``); the tests below check one
property each, so a failure names what broke: the fault code, the time to a safe
output against the case's bound, motion resuming without a reset, recovery
after a reset, and the records of the completed strokes.  A case the runtime
does not pass goes into ``KNOWN`` as ``xfail(strict=True)`` with the file that
needs the change: it turns into a failure the day it is fixed, so the marker
cannot outlive the bug (docs/reliability.md).
"""

from __future__ import annotations

import json

import pytest

from fbpress.hil_sim.faults.matrix import CASES, run_case
from fbpress.runtime.faults import FaultCode

CASE_NAMES = [
    "plc-kill", "plc-freeze", "plc-restart", "heartbeat-freeze",
    "link-drop-FA", "link-drop-DT", "link-drop-BL", "link-drop-FR",
    "sensor-nan", "sensor-spike", "sensor-stuck", "sensor-range", "slug",
    "estop-FA", "estop-DT", "estop-BL", "estop-FR",
    "overrun", "disk-full", "bad-reload", "sigterm", "sigkill",
]

KNOWN: dict[str, dict[str, str]] = {
    "stop": {
        "estop-FR": (
            "FR at −194 mm/s, still accelerating toward its plateau: the slide keeps its acceleration for the "
            "first ms of the stop (the fast cylinders' oil spring) and peaks at −197 mm/s (1.7 %, the check allows "
            "1 %, which it derives from FR's plateau); the stop's damped pump ramp then brings it to rest in "
            "balance on the fast cylinders (p_f 28 → 120 bar → 60 bar) after one rebound up at ≈ 82 mm/s over "
            "≈ 2 mm (hil_sim/plc.py, the stop's damping)"
        ),
    },
}
"""check -> case -> why it fails today (strict xfail: the marker must go with the fix)."""


def _params(names, check: str):
    known = KNOWN.get(check, {})
    return [
        pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=known[n])) if n in known else n for n in names
    ]


SAFETY = [n for n, c in CASES.items() if c.kind not in ("records", "config")]
BOUNDED = [n for n, c in CASES.items() if c.kind in ("link", "data", "window", "timing", "service-stop")]
RECOVERING = [n for n, c in CASES.items() if c.recovers]


def test_the_matrix_has_exactly_the_documented_cases():
    assert list(CASES) == CASE_NAMES
    assert all("lockstep" in c.modes and "realtime" in c.modes for c in CASES.values())


@pytest.mark.parametrize("name", _params(list(CASES), "code"))
def test_the_reaction_carries_the_expected_fault_code(matrix_result, name):
    doc = matrix_result(name)
    assert doc["fault_code"] in doc["expected_codes"], (doc["fault_name"], doc["errors"])


@pytest.mark.parametrize("name", _params(BOUNDED, "bound"))
def test_the_output_is_safe_within_the_acceptance_bound(matrix_result, name):
    doc = matrix_result(name)
    assert doc["detected_after_ms"] is not None, doc["errors"]
    assert doc["safe_after_ms"] is not None, doc["errors"]
    assert 0.0 <= doc["detected_after_ms"] <= doc["safe_after_ms"]
    assert doc["safe_after_ms"] <= doc["bound_ms"], (doc["safe_after_ms"], doc["bound_ms"], doc["bound_rule"])
    # the bound in cycles, which real time is judged by, holds here too (a cycle is a period in lockstep)
    assert doc["safe_after_cycles"] <= doc["bound_cycles"], (doc["safe_after_cycles"], doc["bound_cycles"])


@pytest.mark.parametrize("name", _params(SAFETY, "resume"))
def test_motion_does_not_resume_without_a_reset(matrix_result, name):
    doc = matrix_result(name)
    assert doc["detected_after_ms"] is not None, "the runtime never reacted, so it never stopped"
    assert doc["resumed_without_reset"] is False, doc["notes"]
    assert doc["final_block_safe"] is True


# every safety case with a plant to watch: not plc-kill (the soft-PLC is gone), slug (a return to BDC, not a
# stop) nor overrun (the loop starved; its plant is the stop matrix's, tests/reliability/test_stop_concept.py)
STOPPING = [n for n in SAFETY if n not in ("plc-kill", "slug", "overrun")]


@pytest.mark.parametrize("name", _params(STOPPING, "stop"))
def test_the_press_comes_to_a_safe_stop(matrix_result, name):
    """Judged by the plant: the stop does not speed the slide up, opens no relief, decompresses within the
    stop concept's rate and keeps DT/BL travel small (``hil_sim/faults/response.py``, ``judge``)."""
    doc = matrix_result(name)
    stop = {k: v for k, v in doc["checks"].items() if k.startswith("stop_")}
    assert doc["plant_response"] is not None and stop, doc["errors"]
    assert all(stop.values()), ({k for k, v in stop.items() if not v}, doc["plant_response"])


@pytest.mark.parametrize("name", _params(RECOVERING, "recovery"))
def test_a_reset_and_a_new_cycle_start_bring_motion_back(matrix_result, name):
    doc = matrix_result(name)
    assert doc["recovers_after_reset"] is True, doc["notes"]


@pytest.mark.parametrize("name", _params([n for n in CASES if n != "disk-full"], "records"))
def test_every_completed_strokes_trace_survives(matrix_result, name):
    doc = matrix_result(name)
    assert doc["strokes_completed"] >= 1, "the case must have records to lose"
    assert doc["records_lost"] == 0 and doc["strokes_lost"] == 0
    assert doc["traces_missing"] == [] and doc["trace_problems"] == []
    assert doc["traces_intact"] == doc["strokes_completed"]
    assert doc.get("first_run_traces_overwritten", []) == []


@pytest.mark.parametrize("name", _params(list(CASES), "errors"))
def test_the_case_ran_without_errors(matrix_result, name):
    doc = matrix_result(name)
    assert doc["errors"] == []
    assert doc["attempts"] == 1


# --------------------------------------------------------------------------
# case specifics
# --------------------------------------------------------------------------
@pytest.mark.parametrize("variant", ["enospc", "read-only"])
def test_a_full_or_read_only_trace_directory_is_counted_and_the_press_keeps_running(matrix_result, variant):
    doc = matrix_result("disk-full", variant=variant)
    assert doc["skipped"] is None, doc["skipped"]
    assert doc["strokes_lost"] == 1
    assert doc["records_lost"] == doc["lost_rows_from_summaries"] > 0
    assert doc["lost_summaries_kept"] is True and doc["trace_errors"][0]
    assert doc["strokes_after_space_back"] >= 1
    assert doc["fault_code"] == FaultCode.NONE and doc["traces_missing"] == doc["strokes_refused"]
    assert doc["trace_problems"] == [] and doc["errors"] == []
    assert doc["safe_after_ms"] is None  # not a safety fault: nothing is stopped


def test_invalid_reloads_are_rejected_whole_and_name_the_file(matrix_result):
    doc = matrix_result("bad-reload")
    assert set(doc["rejected"]) == {
        "toml-syntax", "unknown-key-and-range", "wrong-type", "sections-disagree", "restart-only", "not-utf8",
    }
    assert all(doc["rejected"].values())
    # every rejection says where: file and key (the syntax and encoding errors: file and position)
    for name, lines in doc["reload_errors"].items():
        assert lines, name
    assert any("supervision.stale_cycles" in e for e in doc["reload_errors"]["unknown-key-and-range"])
    assert any("loop.rate_hzz: unknown key" in e for e in doc["reload_errors"]["unknown-key-and-range"])
    assert any("control.FA.gains.Kp" in e for e in doc["reload_errors"]["wrong-type"])
    assert any("plc.port" in e for e in doc["reload_errors"]["restart-only"])
    assert doc["running_config_kept"] is True
    assert doc["valid_reload_applied_at_idle"] is True
    assert doc["strokes_during"] >= 2 and doc["fault_code"] == FaultCode.NONE


def test_sigkill_leaves_it_to_the_plc_watchdog(matrix_result):
    doc = matrix_result("sigkill")
    from fbpress.hil_sim.plc import PlcConfig

    wd_ms = PlcConfig().watchdog_timeout_s * 1e3
    assert doc["plc_watchdog_tripped_after_ms"] is not None
    assert doc["plc_watchdog_tripped_after_ms"] <= wd_ms + 2.0  # one scan of slack each side
    assert doc["plc_safe_after_ms"] == doc["plc_watchdog_tripped_after_ms"]
    assert doc["stage_after_restart"] == "FAULT" and doc["fault_code_after_restart"] == FaultCode.PLC_WATCHDOG


def test_sigterm_writes_the_shutdown_block_at_once(matrix_result):
    doc = matrix_result("sigterm")
    assert doc["fault_code"] == FaultCode.SHUTDOWN and doc["safe_after_ms"] is not None
    assert doc["stage_after_restart"] == "FAULT"  # the PLC's watchdog latched while the service was away


def test_link_faults_keep_the_plc_safe_until_its_watchdog_at_the_latest(matrix_result):
    from fbpress.hil_sim.plc import PlcConfig

    wd_ms = PlcConfig().watchdog_timeout_s * 1e3
    for name in ("plc-freeze", "plc-restart", "link-drop-BL", "heartbeat-freeze"):
        doc = matrix_result(name)
        assert doc["plc_safe_after_ms"] is not None, name
        assert doc["plc_safe_after_ms"] <= wd_ms + 2.0, (name, doc["plc_safe_after_ms"])


def test_the_document_has_the_required_keys_and_is_strict_json(matrix_result):
    doc = matrix_result("sensor-nan")
    keys = {"fault", "detected_after_ms", "safe_after_ms", "fault_code", "resumed_without_reset", "records_lost"}
    assert keys <= set(doc)
    assert doc["fault"] == "sensor-nan" and doc["mode"] == "lockstep"
    assert json.loads(json.dumps(doc, allow_nan=False)) == doc


def test_run_case_refuses_unknown_names_and_bad_arguments():
    with pytest.raises(KeyError, match=r"unknown fault case 'plc-explode'.*plc-kill"):
        run_case("plc-explode")
    with pytest.raises(ValueError, match="strokes_before"):
        run_case("sensor-nan", strokes_before=-1)
    with pytest.raises(ValueError, match="mode"):
        run_case("sensor-nan", mode="sometimes")
