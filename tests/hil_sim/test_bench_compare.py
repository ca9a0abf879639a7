"""``fbpress bench --config A --config B``: the same bench once per config, one table side by side."""

from __future__ import annotations

import json


def test_two_configs_run_the_same_bench_side_by_side(tmp_path, capsys):
    from fbpress.runtime.cli import main
    from fbpress.runtime.config import preset_path

    shipped = preset_path("s7-1200")  # the config the default link (s7-1200) runs
    slow = tmp_path / "soft.toml"
    # same runtime, FA's proportional gain a tenth: FA must come out differently, the rest of the bench the same
    text = shipped.read_text()
    from fbpress.runtime.config import load_config

    kp = load_config(shipped).control.FA.gains.Kp
    slow.write_text(_with_fa_kp(text, kp / 10.0))
    out = tmp_path / "o"
    rc = main(["bench", "--controller", "pid", "--strokes", "1", "--config", str(shipped), "--config", str(slow),
               "--out", str(out), "--json", "--no-plots"])
    assert rc == 0
    cap = capsys.readouterr()
    docs = json.loads(cap.out)["configs"]
    assert set(docs) == {"s7-1200", "soft"}
    for name in docs:
        assert (out / name / "bench.json").is_file()
        assert docs[name]["controllers"]["pid"]["strokes"] == 1
    assert docs["soft"]["bench"]["config"] == str(slow)
    fa = {n: docs[n]["controllers"]["pid"]["stages"]["FA"]["rms_error_mm_s"] for n in docs}
    assert fa["s7-1200"] != fa["soft"]
    rows = [line for line in cap.err.splitlines() if line.startswith("pid [")]
    assert [r.split("]")[0] + "]" for r in rows] == ["pid [s7-1200]", "pid [soft]"]
    assert f"{fa['soft']:.2f}" in rows[1]


def _with_fa_kp(text: str, kp: float) -> str:
    import tomlkit

    doc = tomlkit.parse(text)
    doc.setdefault("control", tomlkit.table()).setdefault("FA", tomlkit.table()).setdefault(
        "gains", tomlkit.table())["Kp"] = kp
    return tomlkit.dumps(doc)
