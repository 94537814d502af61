"""``torchplan bench env`` runs end to end in its quick mode and writes its table."""

from __future__ import annotations

import json

from torchplan.bench import env as bench_env


def test_bench_env_quick(tmp_path, capsys):
    out = tmp_path / "env.json"
    code = bench_env.main(
        ["--quick", "--envs", "torchplan/Maze2D-v0", "--sizes", "1,8", "--out", str(out)]
    )
    assert code == 0
    report = json.loads(out.read_text())
    rows = report["rows"]
    assert [r["num_envs"] for r in rows] == [1, 8]
    assert all(r["native_cpu_steps_s"] > 0 and r["sync_cpu_steps_s"] > 0 for r in rows)
    assert "speedup" in capsys.readouterr().out
