"""sim.validate: the robot network's validation suite runs its sweeps, totals them and resumes."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from sim import validate


def test_validation_suite_totals_resumes_and_guards_its_flags(tmp_path: Path, monkeypatch) -> None:
    # the suite's three parts at the smallest size: two exported objects, one kind, one table of two
    monkeypatch.setattr(validate, "OBJECT_KINDS", ("blob", "U"))
    monkeypatch.setattr(validate, "OBJECTS_PER_KIND", 1)
    monkeypatch.setattr(validate, "TOOLS", 1)
    monkeypatch.setattr(validate, "SUITES", (
        ("objects", "irregular", ("--num-envs", "1", "--seed", "13")),
        ("kinds", "box", ("--num-envs", "2", "--seed", "21", "--grip-force", "20", "--kinds", "box")),
        ("clear", "tables", ("--num-envs", "1", "--seed", "23", "--task", "clear", "--objects", "2",
                             "--kinds", "box,sphere")),
        ("tools", "tools", ("--num-envs", "1", "--seed", "17")),
    ))
    argv = ["--checkpoint", "tabletop-depth", "--out", str(tmp_path)]
    result = validate.main(argv)
    rows = {r["sweep"]: r for r in result["rows"]}
    assert (rows["irregular"]["trials"], rows["box"]["trials"], rows["tables"]["trials"]) == (2, 2, 2)
    assert sorted(rows["irregular"]["per_object"]) == ["U_0", "blob_0"]
    assert list(rows["tools"]["per_object"]) == ["tool_0"] and rows["tools"]["trials"] == 1
    for name, r in rows.items():  # each row is its sweep's own count
        s = json.loads((tmp_path / name / "summary.json").read_text())
        assert r["successes"] == (s["objects_removed"] if name == "tables" else s["successes"])
    assert result["successes"] == sum(r["successes"] for r in rows.values()) and result["trials"] == 7
    assert result["suites"]["kinds"] == [rows["box"]["successes"], 2]
    assert "| **all** | |" in (tmp_path / "validation.md").read_text()
    # a finished sweep is read, not run again; one of other flags is run again
    stamp = (tmp_path / "box" / "outcomes.csv").stat().st_mtime_ns
    assert validate.main(argv)["successes"] == result["successes"]
    assert (tmp_path / "box" / "outcomes.csv").stat().st_mtime_ns == stamp
    again = validate.main(argv + ["--", "--span", "--candidates", "2"])  # the controller's own options
    assert (tmp_path / "box" / "outcomes.csv").stat().st_mtime_ns != stamp
    assert again["sweep_flags"] == ["--span", "--candidates", "2"]
    s = json.loads((tmp_path / "box" / "summary.json").read_text())
    assert s["span"] is True and s["candidates"] == 2
    with pytest.raises(SystemExit, match="--seed after -- would change the suite"):
        validate.main(argv + ["--", "--seed", "1"])
