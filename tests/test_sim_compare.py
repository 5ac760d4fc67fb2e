"""sim.compare: the grid of cells, resume, and the report (the sweeps themselves are tested in test_sim_sweep)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sim import compare, stats, sweep


def test_compare_grid_report_and_resume(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[list[str]] = []

    def fake_run(args):  # noqa: ANN001, ANN202  (stands in for a physics sweep)
        calls.append([args.checkpoint, args.mode, str(args.start_height), str(args.objects)])
        wins = 300 if args.mode == "closed" else 200
        lo, hi = stats.wilson_interval(wins, args.num_envs)
        out = Path(args.out)
        out.mkdir(parents=True)
        summary = {"num_envs": args.num_envs, "success_rate": wins / args.num_envs, "ci95": [lo, hi],
                   "grasps_per_s": 5.0, "seed": args.seed, "resolution": args.resolution,
                   "physics": args.physics, "kinds": args.kinds.split(",")}
        (out / "summary.json").write_text(json.dumps(summary))
        rows = "".join(f"{i},{int(i < wins)}\n" for i in range(args.num_envs))  # the first `wins` envs succeed
        (out / "outcomes.csv").write_text("env,success\n" + rows)
        return summary

    monkeypatch.setattr(sweep, "run", fake_run)
    argv = ["--checkpoint", "hrg=runs/a", "--checkpoint", "gg=runs/b", "--heights", "0.3", "0.55",
            "--objects", "1", "3", "--out", str(tmp_path / "cmp")]
    rows = compare.run(compare.parse_args(argv))
    assert len(rows) == 2 * 2 * 2 * 2 == len(calls)
    assert {c[0] for c in calls} == {"runs/a", "runs/b"}
    md = (tmp_path / "cmp" / "results.md").read_text()
    assert md.count("\n| hrg |") == 8 and "75.0%" in md and "50.0%" in md
    # 400 envs: the 95% interval is within +-5 points at any rate
    assert all((r["ci95"][1] - r["ci95"][0]) / 2 <= 0.05 for r in rows)
    assert (tmp_path / "cmp" / "compare.png").is_file()
    # paired tables: closed - open = +25 points on the same envs; the models tie
    assert "| hrg: closed - open | 0.3 | 1 | +25.0 |" in md
    assert "| gg - hrg (closed) | 0.3 | 1 | +0.0 | +0.0 to +0.0 |" in md
    # --against another grid (here: itself) reports env-by-env agreement
    both = compare.run(compare.parse_args(argv + ["--against", str(tmp_path / "cmp")]))
    assert all(r["agreement"] == 1.0 for r in both)
    assert "same outcome" in (tmp_path / "cmp" / "results.md").read_text()
    calls.clear()
    again = compare.run(compare.parse_args(argv))  # finished cells are not rerun
    assert calls == [] and [r["success_rate"] for r in again] == [r["success_rate"] for r in rows]
    with pytest.raises(SystemExit, match="other settings"):  # a finished cell of another grid
        compare.run(compare.parse_args(argv + ["--kinds", "sphere"]))
    with pytest.raises(SystemExit, match="NAME=DIR"):
        compare.cells(compare.parse_args(["--checkpoint", "nodir"]))


def test_paired_difference() -> None:
    """Mean and interval of paired differences; mismatched envs are refused."""
    a, b = np.array([1, 1, 1, 0]), np.array([1, 0, 0, 0])
    d, lo, hi = compare.paired_difference(a, b)
    assert d == 0.5 and lo < 0.5 < hi and abs((hi - lo) / 2 - 1.96 * np.std([0, 1, 1, 0], ddof=1) / 2) < 1e-12
    with pytest.raises(ValueError, match="same envs"):
        compare.paired_difference(a, b[:3])
