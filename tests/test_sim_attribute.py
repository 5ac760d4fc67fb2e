"""sim.attribute: each failed network grasp beside the oracle's of the same env, on outcomes.csv rows."""
from __future__ import annotations

import csv
from pathlib import Path

import pytest

from sim import attribute
from sim.tasks.grasp import COLUMNS


def _row(env: int, obj: str, success: int, *, x: float = 0.0, z: float = 0.03, psi: float = 0.0,
         lift: float = 0.0, valid: int = 1) -> dict[str, str]:
    values = [env, obj, success, 0, lift, 0.0, x, 0.0, z, psi, 0.05, 0.9, valid]
    return {k: str(v) for k, v in zip(COLUMNS, values)}


def _write(folder: Path, rows: list[dict[str, str]]) -> Path:
    folder.mkdir()
    with open(folder / "outcomes.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
    return folder


def test_each_failure_gets_its_first_fitting_cause(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    oracle = [_row(i, "ball" if i < 4 else "box", 1) for i in range(7)] + [_row(7, "box", 0)]
    net = [
        _row(0, "ball", 1),
        _row(1, "ball", 0, valid=0, x=0.5),                 # no plan at all, however far
        _row(2, "ball", 0, lift=0.03, x=0.05),              # rose, then lost: the lift first
        _row(3, "ball", 0, z=0.04),                         # 1 cm above the oracle's height
        _row(4, "box", 0, x=0.03),                          # 3 cm off
        _row(5, "box", 0, psi=1.0 + 3.14159265),            # 57 degrees modulo a half turn
        _row(6, "box", 0, psi=0.2, z=0.034),                # near in every respect
        _row(7, "box", 0),                                  # the oracle failed too
    ]
    res = attribute.main([str(_write(tmp_path / "net", net)), str(_write(tmp_path / "oracle", oracle))])
    ball, box = res["per_object"]["ball"], res["per_object"]["box"]
    assert (ball["envs"], ball["network"], ball["oracle"]) == (4, 1, 4)
    assert ball["no grasp found"] == ball["dropped at the lift"] == ball["too high"] == 1
    assert box["wrong point"] == box["wrong angle"] == box["missed, near the oracle's grasp"] == 1
    assert box["oracle_failed_too"] == 1 and res["total"]["envs"] == 8
    assert sum(res["total"][c] for c in attribute.CAUSES) == 6
    out = capsys.readouterr().out
    assert "| ball | 1/4 | 4/4 | 1 | 1 |  | 1 |" in out and "| **all** | 1/8 | 7/8 |" in out


def test_other_envs_are_refused(tmp_path: Path) -> None:
    a = _write(tmp_path / "a", [_row(0, "ball", 1)])
    b = _write(tmp_path / "b", [_row(0, "box", 1)])
    with pytest.raises(SystemExit, match="env 0 holds ball against box"):
        attribute.main([str(a), str(b)])
    c = _write(tmp_path / "c", [_row(0, "ball", 1), _row(1, "ball", 1)])
    with pytest.raises(SystemExit, match="1 envs against 2"):
        attribute.main([str(a), str(c)])
