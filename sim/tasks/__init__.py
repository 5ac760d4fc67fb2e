"""The simulator's tasks by name (paper §IV), one module each behind one registry.

A task owns what happens around the attempts (sim.rollout.make_attempt on MJX, sim.native's
twin on C MuJoCo): how many attempts an env gets and what is done between them, the per-env
outcome, the sweep's summary figures, outcomes.csv's rows and the line the command line
prints. Both physics paths and sim.sweep run a task through this interface alone, so a new task
is one module here plus one line in ``TASKS``. The moved-object variants (--move, --drift) are
not tasks: they move objects during any task's descent (sim.handling).

A task module defines:
    NAME, COLUMNS                                  its name and outcomes.csv's columns
    check(cfg)                                     ValueError for a SimConfig it cannot run
    attempts(objects, max_attempts) -> int         attempts per env
    mjx_episode(cfg, idx, attempt) -> fn(m, params, q_start, net) -> outcome dict
    native_episode(batch, cfg, q_start, attempt) -> outcome dict   (batched, numpy)
    summary(out, objects, run_s) -> dict           the sweep's figures (merged into summary.json)
    object_outcomes(out, i, objects) -> [(object, success)]   env i's outcome per object
    row(out, i, objects, placed) -> list           env i's outcomes.csv values, in COLUMNS order
    report(summary) -> str | None                  the command line's line
"""
from __future__ import annotations

import importlib
from types import ModuleType

TASKS: dict[str, str] = {
    "grasp": "sim.tasks.grasp",  # one attempt per env
    "clear": "sim.tasks.clear",  # attempts until the table is clear (VGN's clutter removal)
}


def names() -> tuple[str, ...]:
    """The registered tasks."""
    return tuple(TASKS)


def get(name: str) -> ModuleType:
    """A task's module; a clear error naming the tasks."""
    if name not in TASKS:
        raise ValueError(f"task {name!r}: choose from {names()}")
    return importlib.import_module(TASKS[name])
