"""The bench on an S7-1200's timing against the ideal link, side by side: the PID row's rms per stage.

Runs ``fbpress bench --controller pid`` twice with the same strokes and seed — once on ``--s7-timing
ideal`` with the built-in defaults (500 Hz), once on ``--s7-timing TIMING`` with ``--config`` (default
``runtime/presets/s7-1200.toml``) — and prints both rows, their ratios and the limits the S7-timing
issue sets (FA ≤ 2×, DT ≤ 1.0 mm/s, BL_load and FR ≤ 1.3× the ideal figure). Run from the repo root::

    python benchmarks/s7_timing_acceptance.py [--strokes 20] [--timing s7-1200] [--config C] [--realtime]
        [--seeds 0,1] [--json OUT.json]

With several seeds each row is the mean of the per-seed rms figures (the plant's sensor noise and the
link's jitter differ per seed; one 3-stroke run moves the DT figure by ±30 %).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("FA", "DT", "BL_noload", "BL_load", "FR")
LIMITS = {"FA": ("ratio", 2.0), "DT": ("abs", 1.0), "BL_load": ("ratio", 1.3), "FR": ("ratio", 1.3)}
"""The acceptance: FA at most 2× the ideal rms, DT at most 1.0 mm/s, BL_load and FR at most 1.3×."""


def bench(timing: str, config: Path | None, strokes: int, seed: int, realtime: bool, out: Path) -> dict:
    """One ``fbpress bench --controller pid`` run; its JSON document."""
    cmd = [sys.executable, "-m", "fbpress.runtime.cli", "bench", "--controller", "pid", "--strokes", str(strokes),
           "--s7-timing", timing, "--seed", str(seed), "--no-plots", "--no-progress", "--json", "--out", str(out)]
    cmd += ["--realtime"] if realtime else []
    cmd += ["--config", str(config)] if config is not None else []
    p = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({p.returncode}):\n{p.stderr[-3000:]}")
    return json.loads(p.stdout)


def row(doc: dict) -> dict:
    """rms per stage [mm/s], strokes and faults of the PID row."""
    c = doc["controllers"]["pid"]
    return {
        "rms_mm_s": {s: c["stages"][s]["rms_error_mm_s"] for s in STAGES},
        "strokes": c["strokes"], "attempted": c["attempted"], "faults": c["faults"],
        "rate_hz": doc["loop"]["rate_hz"],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--strokes", type=int, default=20)
    ap.add_argument("--timing", default="s7-1200")
    ap.add_argument("--config", type=Path, default=ROOT / "runtime" / "presets" / "s7-1200.toml")
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--realtime", action="store_true", help="the soft-PLC in its own process, on the wall clock")
    ap.add_argument("--json", metavar="OUT")
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    runs: dict[str, list[dict]] = {"ideal": [], args.timing: []}
    with tempfile.TemporaryDirectory() as tmp:
        for seed in seeds:
            for name, timing, config in (("ideal", "ideal", None), (args.timing, args.timing, args.config)):
                out = Path(tmp) / f"{name}-{seed}"
                runs[name].append(row(bench(timing, config, args.strokes, seed, args.realtime, out)))
    mean = {n: {s: sum(r["rms_mm_s"][s] for r in rs) / len(rs) for s in STAGES} for n, rs in runs.items()}
    ideal, real = mean["ideal"], mean[args.timing]
    verdict = {}
    for s, (kind, lim) in LIMITS.items():
        verdict[s] = real[s] <= (lim * ideal[s] if kind == "ratio" else lim)
    mode = "real time" if args.realtime else "lockstep"
    print(f"PID row, {mode}, {args.strokes} strokes × seeds {seeds}; rms on the true speed, mm/s")
    print(f"{'':28s}" + "".join(f"{s:>10s}" for s in STAGES) + "   strokes  faults")
    for name, label in (("ideal", "ideal, defaults"), (args.timing, f"{args.timing}, {args.config.name}")):
        rs = runs[name]
        st = f"{sum(r['strokes'] for r in rs)}/{sum(r['attempted'] for r in rs)}"
        print(f"{label:28s}" + "".join(f"{mean[name][s]:10.2f}" for s in STAGES) +
              f"   {st:>7s}  {sum(r['faults'] for r in rs):6d}")
    print(f"{'ratio':28s}" + "".join(f"{real[s] / ideal[s]:9.2f}×" for s in STAGES))
    lims = {s: (f"≤ {lim:g}×" if kind == "ratio" else f"≤ {lim:g}") for s, (kind, lim) in LIMITS.items()}
    print(f"{'limit':28s}" + "".join(f"{lims.get(s, '-'):>10s}" for s in STAGES))
    print(f"{'met':28s}" + "".join(f"{('yes' if verdict[s] else 'NO') if s in verdict else '-':>10s}" for s in STAGES))
    faults = sum(r["faults"] for rs in runs.values() for r in rs)
    ok = all(verdict.values()) and faults == 0
    print("acceptance: " + ("met" if ok else "NOT met"))
    if args.json:
        Path(args.json).write_text(json.dumps({"runs": runs, "mean": mean, "met": verdict, "faults": faults}, indent=1))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
