"""Where the real-time soak puts the loop and the soft-PLC (``benchmarks/soak.py --loop-cpu/--plc-cpus``)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

import soak


def _resolve(monkeypatch, cpus, *argv):
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: set(cpus))
    ap = argparse.ArgumentParser()
    ap.add_argument("--loop-cpu", type=int, default=-1)
    ap.add_argument("--plc-cpus", default=None)
    args = ap.parse_args(list(argv))
    soak._placement(ap, args)
    return args.loop_cpu, args.plc_cpus


def test_by_default_nothing_is_pinned(monkeypatch):
    assert _resolve(monkeypatch, {0, 1}) == (None, None)


def test_a_pinned_loop_leaves_the_other_cpus_to_the_soft_plc(monkeypatch):
    assert _resolve(monkeypatch, {0, 1}, "--loop-cpu", "1") == (1, {0})
    assert _resolve(monkeypatch, {0, 1, 2, 3}, "--loop-cpu", "3") == (3, {0, 1, 2})
    assert _resolve(monkeypatch, {0}, "--loop-cpu", "0") == (0, None)  # nothing left: the soft-PLC shares it


def test_explicit_cpus_are_taken(monkeypatch):
    assert _resolve(monkeypatch, {0, 1, 2}, "--loop-cpu", "0", "--plc-cpus", "1,2") == (0, {1, 2})


@pytest.mark.parametrize(
    ("argv", "names"),
    [
        (("--loop-cpu", "7"), "--loop-cpu 7"),
        (("--plc-cpus", "0,x"), "--plc-cpus '0,x'"),
        (("--plc-cpus", "5"), "--plc-cpus '5'"),
    ],
)
def test_a_cpu_this_process_may_not_use_is_refused_by_name(monkeypatch, capsys, argv, names):
    with pytest.raises(SystemExit):
        _resolve(monkeypatch, {0, 1}, *argv)
    assert names in capsys.readouterr().err
