"""control.learning: stroke-to-stroke iterative learning on a toy plant whose disturbance recurs by position."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fbpress.runtime.control.learning import LearningConfig, StageTable, StrokeLearning

DT = 0.002
LO, HI = 0.0, 0.010  # a 10 mm stage
PLATEAU = 0.010  # 10 mm/s
K = 1000.0  # actuator units per m/s (the feed-forward's gain)
TAU = 0.010  # the toy actuator's lag


def _learning(**cfg) -> StrokeLearning:
    c = LearningConfig(enabled=True, stages=["BL"], **cfg)
    return StrokeLearning(c, {"BL": (LO, HI)}, {"BL": PLATEAU}, {"BL": K}, {"BL": 10.0 * K}, DT)


def _disturbance(x: float) -> float:
    """A speed loss of 4 mm/s between 4 and 6 mm, every stroke at the same place (a tool event)."""
    return -0.004 if 0.004 <= x < 0.006 else 0.0


def _stroke(lrn: StrokeLearning, sign: float = 1.0, noise: float = 0.0, rng=None, disturbance=_disturbance):
    """One stroke of a first-order actuator driving the slide: feed-forward K·r plus the learnt term.

    ``sign`` = -1 makes the plant answer the learnt term the wrong way round (a mis-wired learning gain).
    Returns the rms speed error of the stroke [m/s].
    """
    x, v, errs = LO, PLATEAU, []
    while x < HI:
        est = v + (rng.normal(0.0, noise) if noise else 0.0)
        u = K * PLATEAU + lrn.step("BL", x, PLATEAU - est)
        v_cmd = PLATEAU + sign * (u - K * PLATEAU) / K + disturbance(x)
        v += DT / TAU * (v_cmd - v)
        x += v * DT
        errs.append(PLATEAU - v)
    lrn.end_stroke(completed=True)
    return math.sqrt(float(np.mean(np.square(errs))))


def test_table_interpolates_between_bin_centres_and_holds_at_the_edges():
    t = StageTable(0.0, 0.010, 0.001, K, 100.0)
    t.u = [float(i) for i in range(t.n)]
    assert t.n == 10
    assert t.value(0.0005) == pytest.approx(0.0)  # first centre
    assert t.value(0.0010) == pytest.approx(0.5)  # halfway between centres 0 and 1
    assert t.value(0.0095) == pytest.approx(9.0)
    assert t.value(-1.0) == 0.0 and t.value(1.0) == 9.0
    assert t.bin_of(-1.0) == 0 and t.bin_of(1.0) == 9 and t.bin_of(0.0042) == 4


def test_learning_cancels_a_disturbance_that_recurs_by_position():
    lrn = _learning(gain=0.5, lead_s={"BL": TAU}, q_bins={"BL": 1}, forgetting=0.0, bin_s=0.004)
    rms = [_stroke(lrn) for _ in range(10)]
    assert rms[-1] <= 0.5 * rms[0]  # the learning's target: after 10 strokes ≤ half of stroke 1
    assert all(r <= 1.1 * rms[0] for r in rms)  # and never worse than the plain controller by > 10 %
    assert lrn.strokes_learnt == 10 and lrn.reverts == 0


def test_without_learning_nothing_changes():
    lrn = _learning(gain=1e-9, lead_s={"BL": TAU})
    rms = [_stroke(lrn) for _ in range(3)]
    assert rms[2] == pytest.approx(rms[0], rel=1e-3)


def test_the_guard_reverts_halves_the_gain_and_freezes_a_stage_learning_makes_worse():
    lrn = _learning(gain=1.0, lead_s={"BL": TAU}, q_bins={"BL": 0}, forgetting=0.0, max_reverts=2)
    plain = _stroke(lrn, sign=-1.0)  # stroke 1: empty table, the reference
    rms = [_stroke(lrn, sign=-1.0) for _ in range(12)]
    table = lrn.tables["BL"]
    assert lrn.reverts == 2 and table.frozen and table.gain_scale == pytest.approx(0.25)
    # learning the wrong way round costs a stroke now and then, and then nothing
    assert sum(r > 1.1 * plain for r in rms) <= 2
    assert rms[-1] <= 1.1 * plain


def test_a_faulted_stroke_teaches_nothing_and_reset_forgets():
    lrn = _learning(gain=0.5, lead_s={"BL": TAU})
    _stroke(lrn)
    learnt = list(lrn.tables["BL"].u)
    assert any(learnt)
    # a stroke cut by a fault: errors accumulated, then dropped
    for i in range(100):
        lrn.step("BL", LO + i * 1e-5, 0.05)
    lrn.end_stroke(completed=False)
    assert lrn.tables["BL"].u == learnt and lrn.strokes_rejected == 1
    assert lrn.tables["BL"].n_samples == 0
    lrn.reset()
    assert lrn.tables["BL"].is_zero and lrn.tables["BL"].reference_rms is None


def test_a_noise_burst_stays_bounded():
    rng = np.random.default_rng(0)
    lrn = _learning(gain=1.0, lead_s={"BL": TAU}, limit_fraction=0.1, error_clip_m_s=0.005)
    limit = lrn.tables["BL"].limit
    for _ in range(3):
        _stroke(lrn)
    for _ in range(5):  # a burst of estimate noise 100× the disturbance
        _stroke(lrn, noise=0.4, rng=rng)
        u = np.asarray(lrn.tables["BL"].u)
        assert np.all(np.abs(u) <= limit + 1e-12)
        # one update moves a bin by at most gain · K · clip
    before = np.asarray(lrn.tables["BL"].u)
    _stroke(lrn, noise=0.4, rng=rng)
    step = np.abs(np.asarray(lrn.tables["BL"].u) - before)
    assert step.max() <= 1.0 * K * 0.005 + 1e-9 + 0.02 * limit


def test_stages_without_a_table_get_nothing():
    lrn = _learning()
    assert lrn.step("FA", 0.01, 0.1) == 0.0
    lrn.idle()
    lrn.end_stroke(completed=True)
    assert "FA" not in lrn.tables


def test_bad_config_is_refused_naming_the_field():
    with pytest.raises(ValueError, match="gain"):
        LearningConfig(gain=0.0)
    with pytest.raises(ValueError, match="stages"):
        LearningConfig(stages=["XX"])
    with pytest.raises(ValueError, match="extra"):
        LearningConfig(gian=0.5)


def test_summary_says_what_an_operator_needs():
    lrn = _learning(gain=0.5, lead_s={"BL": TAU})
    first = _stroke(lrn)
    _stroke(lrn)
    s = lrn.summary()
    assert s["strokes_learnt"] == 2 and s["reverts"] == 0 and s["strokes_rejected"] == 0
    bl = s["stages"]["BL"]
    assert bl["reference_rms_mm_s"] == pytest.approx(1e3 * first, rel=0.05)  # the plain stroke's (estimate = truth)
    assert bl["rms_mm_s"] < bl["reference_rms_mm_s"] and bl["max_abs"] > 0.0 and not bl["frozen"]


@pytest.mark.parametrize(
    ("period_s", "link_delay_s", "lag"),
    [(0.002, 0.0, 8), (0.002, 0.0003, 8), (0.013, 0.0, 1), (0.013, 0.0095, 2), (0.001, 0.02, 36)],
)
def test_the_error_is_attributed_a_lead_plus_the_links_delay_later_in_whole_cycles(period_s, link_delay_s, lag):
    # lead_s 16 ms: at 500 Hz on a fast link 8 cycles; at 77 Hz over an S7-1200 (write + read ≈ 9.5 ms) 2
    c = LearningConfig(enabled=True, stages=["BL"])
    lrn = StrokeLearning(c, {"BL": (LO, HI)}, {"BL": PLATEAU}, {"BL": K}, {"BL": 10.0 * K}, period_s, link_delay_s)
    assert lrn.tables["BL"].lag == lag
