"""Orbax checkpoints of a training run: last k, best by validation accuracy, safe resume.

With several processes (hrg_jax.distributed) every process calls save and restore: orbax
writes each replicated array once and finalises a step only when all processes finished it,
so a process killed mid-save leaves a tmp dir that is skipped, never a half checkpoint."""
from __future__ import annotations

import logging
import warnings
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

log = logging.getLogger("hrg_jax.checkpoint")


def _manager(directory: Path, keep: int, best: bool) -> ocp.CheckpointManager:
    options = ocp.CheckpointManagerOptions(
        max_to_keep=keep,
        create=True,
        cleanup_tmp_directories=True,  # a save killed half-way leaves only a tmp dir: drop it
        best_fn=(lambda m: float(m["val_accuracy"])) if best else None,
        best_mode="max",
        # several processes save together; orbax keys its barriers by step, so the two managers
        # (last k, best) saving the same step need their own barrier names
        multiprocessing_options=ocp.options.MultiprocessingOptions(barrier_sync_key_prefix=directory.name),
    )
    return ocp.CheckpointManager(directory, options=options, item_names=("state", "meta"))


class RunCheckpoints:
    """`workdir/checkpoints` keeps the last `keep` steps; `workdir/best` the best validated one.

    Each checkpoint holds the train state (params, optimizer state, BatchNorm statistics,
    step) and a JSON `meta` item (data-iterator position, epoch, config, history).
    """

    def __init__(self, workdir: str | Path, keep: int) -> None:
        workdir = Path(workdir).resolve()
        self.last = _manager(workdir / "checkpoints", keep, best=False)
        self.best = _manager(workdir / "best", 1, best=True)

    def save(self, step: int, state: Any, meta: dict[str, Any], val_accuracy: float | None = None) -> None:
        """Save `state` and `meta` at `step` (async); also to `best` when validated."""
        args = ocp.args.Composite(state=ocp.args.StandardSave(state), meta=ocp.args.JsonSave(meta))
        if step not in self.last.all_steps():
            self.last.save(step, args=args)
        if val_accuracy is not None and step not in self.best.all_steps():
            self.best.save(step, args=args, metrics={"val_accuracy": float(val_accuracy)})

    def wait(self) -> None:
        """Block until pending saves are on disk."""
        self.last.wait_until_finished()
        self.best.wait_until_finished()

    def latest_step(self) -> int | None:
        """Newest saved step, or None."""
        return self.last.latest_step()

    def restore_latest(self, abstract_state: Any) -> tuple[Any, dict[str, Any]] | None:
        """(state, meta) of the newest readable checkpoint; falls back past corrupt ones."""
        for step in sorted(self.last.all_steps(), reverse=True):
            try:
                restored = self.last.restore(
                    step,
                    args=ocp.args.Composite(
                        state=ocp.args.StandardRestore(abstract_state), meta=ocp.args.JsonRestore()
                    ),
                )
                state, meta = restored["state"], dict(restored["meta"])
                _check_restored(state, meta, step)
                return state, meta
            except Exception as err:  # noqa: BLE001  (any unreadable checkpoint: try the previous)
                msg = (f"checkpoint at step {step} in {self.last.directory} is corrupt or incomplete "
                       f"({type(err).__name__}: {str(err)[:200]}); falling back to the previous one")
                warnings.warn(msg, RuntimeWarning, stacklevel=2)
                log.warning(msg)
        return None

    def restore_best(self, abstract_state: Any) -> tuple[Any, dict[str, Any]] | None:
        """(state, meta) of the best validated checkpoint, or None."""
        step = self.best.best_step()
        if step is None:
            return None
        restored = self.best.restore(
            step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract_state), meta=ocp.args.JsonRestore())
        )
        return restored["state"], dict(restored["meta"])

    def close(self) -> None:
        """Finish pending saves and release the managers."""
        self.wait()
        self.last.close()
        self.best.close()


def _check_restored(state: Any, meta: dict[str, Any], step: int) -> None:
    """Reject a checkpoint whose step disagrees with its meta or whose values are not finite."""
    if int(meta.get("step", -1)) != step:
        raise ValueError(f"meta says step {meta.get('step')} but the checkpoint is step {step}")
    for leaf in jax.tree_util.tree_leaves(state):
        arr = np.asarray(leaf)
        if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            raise ValueError("non-finite values in the restored state")
