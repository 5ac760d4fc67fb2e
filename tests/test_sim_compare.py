"""sim.compare: the grid of cells, resume, and the report (the sweeps themselves are tested in test_sim_sweep)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from sim import compare, sweep


def test_compare_grid_report_and_resume(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[list[str]] = []

    def fake_run(args):  # noqa: ANN001, ANN202  (stands in for a physics sweep)
        calls.append([args.checkpoint, args.mode, str(args.start_height), str(args.objects)])
        wins = 300 if args.mode == "closed" else 200
        lo, hi = sweep.wilson_interval(wins, args.num_envs)
        out = Path(args.out)
        out.mkdir(parents=True)
        summary = {"num_envs": args.num_envs, "success_rate": wins / args.num_envs, "ci95": [lo, hi],
                   "grasps_per_s": 5.0, "seed": args.seed, "resolution": args.resolution,
                   "physics": args.physics, "kinds": args.kinds.split(",")}
        (out / "summary.json").write_text(json.dumps(summary))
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
    calls.clear()
    again = compare.run(compare.parse_args(argv))  # finished cells are not rerun
    assert calls == [] and [r["success_rate"] for r in again] == [r["success_rate"] for r in rows]
    with pytest.raises(SystemExit, match="other settings"):  # a finished cell of another grid
        compare.run(compare.parse_args(argv + ["--kinds", "sphere"]))
    with pytest.raises(SystemExit, match="NAME=DIR"):
        compare.cells(compare.parse_args(["--checkpoint", "nodir"]))
