"""sim.views: a network sweep's envs re-run on native physics, drawn with what the camera saw."""
from __future__ import annotations

import csv
from pathlib import Path

import cv2
import pytest

from sim import sweep, views


def test_views_rerun_a_sweeps_envs_and_draw_them(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """Env by env the native re-run ends as the sweep recorded (the scenes come back from
    summary.json), and the figure has a labelled [depth | Q map] row per env drawn."""
    base = ["--checkpoint", "tabletop-depth", "--kinds", "sphere", "--num-envs", "3", "--seed", "5",
            "--physics", "native", "--mode", "closed", "--resolution", "32"]
    sweep.run(sweep.parse_args(base + ["--out", str(tmp_path / "net")]))
    sweep.run(sweep.parse_args(base[:-6] + ["--physics", "native", "--mode", "oracle", "--out", str(tmp_path / "or")]))
    rows = list(csv.DictReader(open(tmp_path / "net" / "outcomes.csv")))
    fig = views.main([str(tmp_path / "net"), "--oracle", str(tmp_path / "or"), "--envs", "2,0",
                      "--out", str(tmp_path / "fig.png")])
    lines = capsys.readouterr().out.strip().splitlines()[-2:]
    assert [ln.split(":")[0] for ln in lines] == ["env 2 sphere", "env 0 sphere"]
    for ln, i in zip(lines, (2, 0)):
        assert "re-run" not in ln  # the re-run reproduced the sweep's outcome
        assert ("held" in ln) == (rows[i]["success"] == "1")
    img = cv2.imread(str(fig))
    assert img.shape == (2 * (22 + 32 * views.SCALE + 2), 2 * 32 * views.SCALE, 3)
    with pytest.raises(SystemExit, match="envs 0-2"):
        views.main([str(tmp_path / "net"), "--envs", "7", "--out", str(tmp_path / "x.png")])
    with pytest.raises(SystemExit, match="one-grasp sweep"):
        views.main([str(tmp_path / "or"), "--out", str(tmp_path / "x.png")])
