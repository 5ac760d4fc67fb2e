"""The training core: a pure jitted train step and the resumable loop (the loss:
hrg_jax.losses; the validation pass: hrg_jax.eval_pass; the device mesh: hrg_jax.placement).

train_step: (state, batch) -> (state, metrics), jitted with the state donated; batches are
sharded over a 1-D device mesh ('data'), the state replicated, so the same code runs on one
CPU or many devices (XLA reduces BatchNorm statistics and gradients across the mesh).
Several processes (hrg_jax.distributed): the mesh spans every process's devices, each process
draws the same seeded global batch and places only its own shards; checkpoints are saved by
all processes together (so is the exported model), metrics.csv, TensorBoard and config.json
by process 0.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import logging
import math
import os
import signal
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import flax
from flax import traverse_util
import jax
import jax.numpy as jnp
import numpy as np
import optax

from hrg_jax import distributed, models
from hrg_jax.checkpoint import RunCheckpoints
from hrg_jax.config import TrainConfig, parse_args
from hrg_jax.data.loader import Loader
from hrg_jax.data.preprocess import preprocess_spec
from hrg_jax.loading import write_preprocess
from hrg_jax.eval_pass import TRAIN_KEYS, evaluate_loader, make_eval_step
from hrg_jax.losses import MAPS, maps_loss
from hrg_jax.models.conv_ops import kernel_gradients
from hrg_jax.pipeline import make_loaders, make_split_loader, training_pixel_scale, write_bad_log
from hrg_jax.placement import Placement, any_process
from hrg_jax.ensemble import export_ensemble
from hrg_jax.precise_bn import recalibrate
from hrg_jax.runtime import configure_xla, kernel_gradient_form, use_compile_cache

log = logging.getLogger("hrg_jax.train")

class NonFiniteLossError(RuntimeError):
    """The loss became NaN or infinite; the last good checkpoint is kept."""


@flax.struct.dataclass
class TrainState:
    """Everything a step changes: step, params, BatchNorm statistics, optimizer state."""

    step: jax.Array
    params: Any
    batch_stats: Any
    opt_state: Any


def make_optimizer(cfg: TrainConfig, steps_per_epoch: int = 1) -> optax.GradientTransformation:
    """AdamW with the paper's lr and weight decay (§III, Implementation Details); optionally
    a cosine decay over the whole run (the schedule is a function of the step in the state)."""
    return optax.adamw(learning_rate(cfg, steps_per_epoch), weight_decay=cfg.weight_decay)


def learning_rate(cfg: TrainConfig, steps_per_epoch: int = 1) -> float | optax.Schedule:
    """The run's lr: constant (the paper) or a cosine decay to 0 over the run, after a linear
    rise from 0 over the first --lr-warmup share of its steps."""
    lr: float | optax.Schedule = cfg.lr
    total = max(cfg.epochs * steps_per_epoch, 1)
    warm = round(cfg.lr_warmup * total)  # --lr-warmup: a linear rise from 0 first
    if cfg.lr_schedule == "cosine":
        lr = (optax.warmup_cosine_decay_schedule(0.0, cfg.lr, warm, total) if warm
              else optax.cosine_decay_schedule(cfg.lr, total))
    elif warm:
        lr = optax.join_schedules([optax.linear_schedule(0.0, cfg.lr, warm), optax.constant_schedule(cfg.lr)], [warm])
    return lr


def init_state(module: Any, tx: optax.GradientTransformation, key: jax.Array, input_channels: int,
               image_size: int, head_init: str = "torch") -> TrainState:
    """Initial TrainState from `key` (pure: use under jax.eval_shape for shapes); head_init
    "zero" starts the grasp heads' kernels at zero (TrainConfig.head_init)."""
    x = jnp.zeros((1, image_size, image_size, input_channels), jnp.float32)
    variables = module.init(key, x, train=False)
    params = variables["params"]
    if head_init == "zero":
        params = models.zero_heads(params)
    return TrainState(jnp.zeros((), jnp.int32), params, variables.get("batch_stats", {}), tx.init(params))


def make_train_step(module: Any, tx: optax.GradientTransformation, loss: str, width_loss: str = "all",
                    kernel_gradient: str = "product") -> Callable:
    """The pure step `(state, batch) -> (state, metrics)`; the loss sums the four maps.
    kernel_gradient: the convolutions' kernel-gradient form (conv_ops.kernel_gradients; the same
    gradient either way, its last bits and speed differ)."""

    def step(state: TrainState, batch: Mapping[str, jax.Array]) -> tuple[TrainState, dict[str, jax.Array]]:
        def loss_fn(params: Any) -> tuple[jax.Array, tuple[dict[str, jax.Array], Any]]:
            out, updates = module.apply(
                {"params": params, "batch_stats": state.batch_stats}, batch["image"], train=True,
                mutable=["batch_stats"],
            )
            parts = maps_loss(out, batch, loss, width_loss)
            return sum(parts.values()), (parts, updates.get("batch_stats", {}))

        with kernel_gradients(kernel_gradient):
            (total, (parts, new_stats)), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
        updates, opt_state = tx.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        new_state = TrainState(state.step + 1, params, new_stats, opt_state)
        metrics = {"loss": total, "grad_norm": optax.tree.norm(grads), **{f"loss_{k}": v for k, v in parts.items()}}
        return new_state, metrics

    return step


def state_to_tree(state: TrainState) -> dict[str, Any]:
    """The state as the plain dict orbax saves (step, params, batch_stats, opt_state)."""
    return {"step": state.step, "params": state.params, "batch_stats": state.batch_stats,
            "opt_state": state.opt_state}


def tree_to_state(tree: Mapping[str, Any]) -> TrainState:
    """Inverse of ``state_to_tree``."""
    return TrainState(tree["step"], tree["params"], tree["batch_stats"], tree["opt_state"])


class _Interrupt:
    """SIGINT/SIGTERM set a flag; the loop saves and exits at the next step boundary."""

    def __init__(self) -> None:
        self.requested = False
        self._old: dict[int, Any] = {}

    def __enter__(self) -> "_Interrupt":
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread
                pass
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        if self.requested:  # a second Ctrl-C: give up at once
            raise KeyboardInterrupt
        self.requested = True
        print(f"\n[train] signal {signum}: saving a checkpoint, then stopping", file=sys.stderr, flush=True)

    def __exit__(self, *exc: Any) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


def _json_safe(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        return float(x)
    return x


class _MetricsLog:
    """metrics.csv (one row per epoch) and TensorBoard event files in the workdir."""

    FIELDS = ("epoch", "step", "train_loss", "loss_pos", "loss_cos", "loss_sin", "loss_width",
              "val_loss", "val_accuracy", "val_accuracy_topn", "images_per_s", "wall_s", "bad_samples")

    def __init__(self, workdir: Path, enabled: bool = True) -> None:
        self.path = workdir / "metrics.csv"
        self.enabled = enabled  # False on processes other than 0: nothing is written
        self.tb = None
        if not enabled:
            return
        try:
            from tensorboardX import SummaryWriter

            self.tb = SummaryWriter(str(workdir / "tensorboard"))
        except Exception as err:  # noqa: BLE001  (TensorBoard is optional feedback)
            log.warning("TensorBoard disabled: %s", err)

    def row(self, values: dict[str, Any]) -> None:
        """Append one epoch's metrics."""
        if not self.enabled:
            return
        new = not self.path.exists()
        with self.path.open("a", newline="") as f:
            w = csv.DictWriter(f, self.FIELDS, extrasaction="ignore")
            if new:
                w.writeheader()
            w.writerow({k: values.get(k, "") for k in self.FIELDS})
        if self.tb is not None:
            for k, v in values.items():
                if k not in ("epoch", "step") and isinstance(v, (int, float)) and v != "":
                    self.tb.add_scalar(k, v, int(values["step"]))
            self.tb.flush()

    def step(self, step: int, metrics: dict[str, float]) -> None:
        """Per-step scalars to TensorBoard."""
        if self.tb is not None:
            for k, v in metrics.items():
                self.tb.add_scalar(f"step/{k}", v, step)

    def close(self) -> None:
        """Flush and close."""
        if self.tb is not None:
            self.tb.close()


@dataclass
class RunResult:
    """What a finished (or stopped) run reports."""

    workdir: Path
    step: int
    epoch: int
    loss_history: list[float]
    val: dict[str, float] | None
    interrupted: bool = False


def train(cfg: TrainConfig, *, loaders: tuple[Any, Any] | None = None, quiet: bool = False) -> RunResult:
    """Train (or resume) the run of `cfg` in `cfg.workdir`; returns the final step and metrics."""
    cfg.validate()
    if cfg.ensemble > 1:
        return _train_ensemble(cfg, loaders, quiet)
    main = distributed.is_main()  # process 0 writes metrics.csv, TensorBoard and config.json
    quiet = quiet or not main
    workdir = Path(cfg.workdir).resolve()
    workdir.mkdir(parents=True, exist_ok=True)
    _check_config(workdir, cfg, write=main)
    if not quiet:
        print(f"[train] config:\n{cfg.to_json()}", flush=True)

    placement = Placement.create(cfg.num_devices)
    if cfg.batch_size % placement.size:
        raise ValueError(f"--batch-size {cfg.batch_size} is not divisible by {placement.size} devices")
    train_loader, val_loader = loaders if loaders is not None else make_loaders(cfg, workdir)
    n_bad = len(write_bad_log(workdir, train_loader, val_loader))
    if n_bad and not quiet:
        print(f"[train] --skip-bad: {n_bad} bad samples or lines skipped, listed in "
              f"{workdir / 'bad_samples.json'}", flush=True)
    # What the inputs are (window, pixel scale), recorded now: loading a checkpoint of this run
    # needs neither the data pipeline nor the data (hrg_jax.loading).
    is_loader = isinstance(train_loader, Loader)
    preprocess = preprocess_spec(cfg.dataset, cfg.input, cfg.image_size, cfg.crop, cfg.crop_size,
                                 training_pixel_scale(train_loader) if is_loader else None, cfg.level_depth)
    if main:
        write_preprocess(workdir, preprocess)
    channels = models.INPUT_CHANNELS[cfg.input]
    module = models.get(cfg.model, input_channels=channels, **cfg.model_kwargs())
    tx = make_optimizer(cfg, len(train_loader))

    # One seed, named keys (STYLE §5): the init key; the data streams are seeded in the loaders.
    init_key = jax.random.fold_in(jax.random.key(cfg.seed), 0)
    init_fn = lambda k: state_to_tree(init_state(module, tx, k, channels, cfg.image_size, cfg.head_init))
    # restore straight into replicated (every process's) arrays: no host-local detour
    abstract = jax.tree_util.tree_map(lambda s: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=placement.replicated),
                                      jax.eval_shape(init_fn, init_key))
    ckpts = RunCheckpoints(workdir, cfg.keep)
    restored = ckpts.restore_latest(abstract)
    if restored is None:
        tree = jax.jit(init_fn, out_shardings=placement.replicated)(init_key)
        if cfg.init_from:
            start, fresh = pretrained_variables(cfg, tree)
            tree = {**tree, **jax.device_put(start, placement.replicated)}
            if not quiet:
                print(f"[train] weights from {cfg.init_from}"
                      + (f"; {len(fresh)} arrays it lacks start fresh: {', '.join(fresh)}" if fresh else ""), flush=True)
        meta: dict[str, Any] = {"step": 0, "data": train_loader.state(), "history": [], "val": None}
        if not quiet:
            print(f"[train] new run in {workdir}: {cfg.model}, "
                  f"{models.count(tree['params']):,} parameters, {placement.size} device(s), "
                  f"{jax.process_count()} process(es)", flush=True)
    else:
        tree, meta = restored
        tree = jax.device_put(tree, placement.replicated)
        train_loader.restore(meta["data"])
        if not quiet:
            print(f"[train] resuming {workdir} at step {meta['step']} (epoch {meta['data']['epoch']})", flush=True)
    state = tree_to_state(tree)

    step_fn = jax.jit(make_train_step(module, tx, cfg.loss, cfg.width_loss, kernel_gradient_form()), donate_argnums=0,
                      in_shardings=(placement.replicated, placement.batch),
                      out_shardings=(placement.replicated, placement.replicated))
    eval_fn = _eval_fn(module, cfg, placement)
    history: list[float] = list(meta["history"])
    step = int(meta["step"])
    val = meta.get("val")
    logbook = _MetricsLog(workdir, enabled=main)
    interrupted = False

    def save(val_accuracy: float | None = None) -> None:
        m = {"step": step, "data": train_loader.state(), "history": history, "val": val,
             "config": json.loads(cfg.to_json())}
        ckpts.save(step, state_to_tree(state), _json_safe(m), val_accuracy=val_accuracy)

    try:
        with _Interrupt() as interrupt:
            while train_loader.state()["epoch"] < cfg.epochs and not (cfg.max_steps and step >= cfg.max_steps):
                epoch = train_loader.state()["epoch"]
                epoch_start = time.perf_counter()
                sums: dict[str, float] = {}
                seen, n_steps = 0, 0
                bar = _progress(len(train_loader), train_loader.state()["batch"], f"epoch {epoch + 1}/{cfg.epochs}", quiet)
                for batch in train_loader:
                    t0 = time.perf_counter()
                    state, metrics = step_fn(state, placement.put_batch(batch, TRAIN_KEYS))
                    metrics = {k: float(v) for k, v in metrics.items()}
                    if not math.isfinite(metrics["loss"]):
                        raise NonFiniteLossError(
                            f"non-finite loss {metrics['loss']} at step {step + 1} (epoch {epoch + 1}); "
                            f"stopping. The last good checkpoint (step {ckpts.latest_step()}) is kept in "
                            f"{workdir / 'checkpoints'}; lower --lr or check the data.")
                    step += 1
                    history.append(metrics["loss"])
                    for k, v in metrics.items():
                        sums[k] = sums.get(k, 0.0) + v
                    seen += len(batch["image"])
                    n_steps += 1
                    logbook.step(step, metrics)
                    if bar is not None:
                        bar.set_postfix(loss=f"{metrics['loss']:.4f}",
                                        img_s=f"{len(batch['image']) / (time.perf_counter() - t0):.1f}")
                        bar.update(1)
                    stop = bool(cfg.max_steps and step >= cfg.max_steps)
                    interrupt.requested = any_process(interrupt.requested)  # all processes save together
                    if (cfg.checkpoint_every and step % cfg.checkpoint_every == 0) or interrupt.requested or stop:
                        save()
                    if interrupt.requested or stop:
                        break
                if bar is not None:
                    bar.close()
                if interrupt.requested:
                    interrupted = True
                    break
                epoch_done = train_loader.state()["epoch"] > epoch
                row: dict[str, Any] = {"epoch": epoch + 1, "step": step,
                                       "wall_s": round(time.perf_counter() - epoch_start, 3)}
                if n_steps:
                    row.update(train_loss=sums["loss"] / n_steps,
                               images_per_s=seen / max(time.perf_counter() - epoch_start, 1e-9),
                               **{f"loss_{k}": sums[f"loss_{k}"] / n_steps for k in MAPS})
                val_acc = None
                if epoch_done and ((epoch + 1) % cfg.eval_every == 0 or epoch + 1 == cfg.epochs):
                    val = evaluate_loader(eval_fn, {"params": state.params, "batch_stats": state.batch_stats},
                                          val_loader, placement, cfg.batch_size)
                    val_acc = val["accuracy"]
                    row.update(val_loss=val["loss"], val_accuracy=val["accuracy"], val_accuracy_topn=val["accuracy_topn"])
                    if not quiet:
                        print(f"[train] epoch {epoch + 1}: val accuracy {val['accuracy']:.4f} "
                              f"(top-{cfg.top_n} {val['accuracy_topn']:.4f}) on {val['n_images']} images", flush=True)
                if epoch_done:
                    row["bad_samples"] = len(write_bad_log(workdir, train_loader, val_loader))
                    logbook.row(row)
                    save(val_acc)
        ckpts.wait()
        if not interrupted and cfg.precise_bn:
            state, val = _precise_bn(module, state, train_loader, val_loader, eval_fn, placement, cfg, quiet)
        if not interrupted:  # every process: orbax writes the exported variables cooperatively
            n_train = len(np.unique(train_loader.dataset.indices)) if is_loader else None
            _export(workdir, cfg, state, step, preprocess, n_train)
    finally:
        ckpts.close()
        logbook.close()
    if interrupted:
        print(f"[train] stopped at step {step}; rerun the same command to resume", file=sys.stderr, flush=True)
    return RunResult(workdir, step, train_loader.state()["epoch"], history, val, interrupted)


def _eval_fn(module: Any, cfg: TrainConfig, placement: Placement) -> Callable:
    """The jitted validation step of the run (replicated out: every process reads it)."""
    return jax.jit(make_eval_step(module, cfg.loss, cfg.top_n, cfg.decoding, cfg.width_loss, cfg.tta),
                   in_shardings=(placement.replicated, placement.batch), out_shardings=placement.replicated)


def _precise_bn(module: Any, state: TrainState, train_loader: Any, val_loader: Any, eval_fn: Callable,
                placement: Placement, cfg: TrainConfig, quiet: bool) -> tuple[TrainState, dict[str, float]]:
    """The final state with BatchNorm statistics re-estimated over ``cfg.precise_bn`` more epochs
    of training batches (hrg_jax.precise_bn; the draws of the epochs after the last, so a rerun
    gives the same bits), and its validation."""
    t0 = time.perf_counter()

    def batches() -> Any:
        for _ in range(cfg.precise_bn):
            yield from train_loader

    jit = lambda fn: jax.jit(fn, in_shardings=(placement.replicated, placement.batch), out_shardings=placement.replicated)
    put = lambda images: placement.put_batch({"image": images}, ("image",))["image"]
    variables = recalibrate(module, {"params": state.params, "batch_stats": state.batch_stats}, batches(), put, jit)
    state = state.replace(batch_stats=jax.device_put(variables["batch_stats"], placement.replicated))
    val = evaluate_loader(eval_fn, {"params": state.params, "batch_stats": state.batch_stats},
                          val_loader, placement, cfg.batch_size)
    if not quiet:
        print(f"[train] precise BatchNorm statistics over {cfg.precise_bn} epoch(s) of training batches "
              f"({time.perf_counter() - t0:.0f} s): val accuracy {val['accuracy']:.4f} "
              f"(top-{cfg.top_n} {val['accuracy_topn']:.4f})", flush=True)
    return state, val


def pretrained_variables(cfg: TrainConfig, tree: Mapping[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """({"params", "batch_stats"}, fresh) from the exported model ``cfg.init_from`` and the
    freshly initialised ``tree``: same model name, every array of the start in the run with its
    shape; arrays only the run has (layers a model override adds, such as HRG-Net's refine
    stages) keep their fresh values and are named in ``fresh``."""
    spec, _, variables = models.load_variables(cfg.init_from)
    if spec["model"] != cfg.model:
        raise ValueError(f"--init-from {cfg.init_from}: it holds a {spec['model']} model, this run trains {cfg.model} "
                         "(--init-from '' trains from scratch)")
    out, fresh = {}, []
    for part in ("params", "batch_stats"):
        want, have = _flat_shapes(tree[part]), _flat_shapes(variables.get(part, {}))
        diff = sorted((k, v) for k, v in have.items() if want.get(k) != v)
        if diff:
            raise ValueError(f"--init-from {cfg.init_from}: its {part} do not match this run's {cfg.model} "
                             f"({models.INPUT_CHANNELS[cfg.input]} input channels, overrides {cfg.model_kwargs()}); "
                             f"first differences (path, shape in the start; the run's): "
                             f"{[(k, v, want.get(k)) for k, v in diff[:3]]}")
        fresh += sorted(f"{part}{k}" for k in set(want) - set(have))
        flat = traverse_util.flatten_dict(jax.device_get(tree[part]))
        flat.update(traverse_util.flatten_dict(variables.get(part, {})))
        out[part] = traverse_util.unflatten_dict(flat)
    return out, fresh


def _flat_shapes(tree: Any) -> dict[str, tuple[int, ...]]:
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {jax.tree_util.keystr(k): tuple(np.shape(v)) for k, v in leaves}


def _progress(total: int, start: int, desc: str, quiet: bool) -> Any:
    if quiet:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=start, desc=desc, unit="batch", dynamic_ncols=True, file=sys.stderr)


def _check_config(workdir: Path, cfg: TrainConfig, write: bool = True) -> None:
    """Save config.json (when `write`), or refuse to resume a workdir made with a different config."""
    path = workdir / "config.json"
    text = cfg.to_json()
    if path.exists():
        new = json.loads(text)
        # a key the saved config lacks was added later, and the run that wrote it used its default
        old = {**json.loads(TrainConfig().to_json()), **json.loads(path.read_text())}
        # Budget fields may change on resume (e.g. more epochs); everything else must match.
        # precise_bn and tta act after the steps (the export; tta also the validation figures): a
        # finished run re-exports with another value, and the steps are the same bits either way
        free = {"max_steps", "eval_every", "keep", "checkpoint_every", "num_workers", "workdir", "preset",
                "precise_bn", "tta"}
        if new.get("lr_schedule") == "constant":
            free.add("epochs")  # more epochs extend a constant-lr run; a cosine schedule depends on them
        diff = sorted(k for k in set(old) | set(new) if k not in free and old.get(k) != new.get(k))
        if diff:
            raise ValueError(f"{path}: this workdir was made with a different config ({', '.join(diff)} differ); "
                             "use a new --workdir or the same flags")
    if write:  # atomically: another process of the run may be reading it right now
        tmp = path.with_name(f".config.json.{os.getpid()}.tmp")
        tmp.write_text(text + "\n")
        os.replace(tmp, path)


def _export(workdir: Path, cfg: TrainConfig, state: TrainState, step: int, preprocess: dict[str, Any],
            train_samples: int | None = None) -> None:
    """Write the final model as an exported model dir (model.json + variables) in the workdir."""
    variables = {"params": state.params}
    if jax.tree_util.tree_leaves(state.batch_stats):
        variables["batch_stats"] = state.batch_stats
    variables = jax.device_get(variables)
    models.save(workdir, cfg.model, models.INPUT_CHANNELS[cfg.input], variables, input_mode=cfg.input,
                overrides=cfg.model_kwargs(), **cfg.decoding._asdict(),
                extra={"source": f"hrg_jax.train step {step}", "step": step, "dataset": cfg.dataset,
                       "init_from": cfg.init_from, "train_samples": train_samples,
                       "image_size": cfg.image_size, "crop": cfg.crop, "tta": cfg.tta, "precise_bn": cfg.precise_bn,
                       "preprocess": preprocess})


def member_config(cfg: TrainConfig, k: int) -> TrainConfig:
    """Member ``k`` of an ensemble run: the recipe with seed ``seed + k`` in WORKDIR/member{k}
    (built-in data generated once, in WORKDIR/data, for every member)."""
    workdir = Path(cfg.workdir)
    data_dir = cfg.data_dir or (str(workdir / "data") if cfg.dataset == "synthetic" else None)
    return dataclasses.replace(cfg, seed=cfg.seed + k, ensemble=1, workdir=str(workdir / f"member{k}"),
                               data_dir=data_dir).validate()


def _train_ensemble(cfg: TrainConfig, loaders: tuple[Any, Any] | None, quiet: bool) -> RunResult:
    """``cfg.ensemble`` members trained one after another (each resumes on its own; a finished one
    only re-exports), then their ensemble exported in WORKDIR and scored on the validation split."""
    if loaders is not None:
        raise ValueError("--ensemble: each member builds its own loaders from its seed; pass no loaders")
    main = distributed.is_main()
    quiet = quiet or not main
    workdir = Path(cfg.workdir).resolve()
    workdir.mkdir(parents=True, exist_ok=True)
    _check_config(workdir, cfg, write=main)
    results = []
    for k in range(cfg.ensemble):
        member = member_config(cfg, k)
        if not quiet:
            print(f"[train] ensemble member {k + 1}/{cfg.ensemble} (seed {member.seed}) in {member.workdir}", flush=True)
        res = train(member, quiet=quiet)
        results.append(res)
        if res.interrupted:
            return RunResult(workdir, res.step, res.epoch, res.loss_history, None, True)
    names = [f"member{k}" for k in range(cfg.ensemble)]
    if main:
        write_preprocess(workdir, json.loads((workdir / "member0" / "preprocess.json").read_text()))
    # every process, as _export: orbax writes the variables cooperatively
    export_ensemble(workdir, [workdir / n for n in names], names, cfg.tta,
                    f"hrg_jax.train ensemble of {cfg.ensemble}", {"precise_bn": cfg.precise_bn})
    _, module, combined = models.load_variables(workdir)
    placement = Placement.create(cfg.num_devices)
    val_loader = make_split_loader(member_config(cfg, 0), workdir, "val", cfg.batch_size)
    val = evaluate_loader(_eval_fn(module, cfg, placement), jax.device_put(combined, placement.replicated),
                          val_loader, placement, cfg.batch_size)
    if not quiet:
        print(f"[train] ensemble of {cfg.ensemble}: val accuracy {val['accuracy']:.4f} "
              f"(top-{cfg.top_n} {val['accuracy_topn']:.4f}) on {val['n_images']} images -> {workdir}", flush=True)
    history = [x for r in results for x in r.loss_history]
    return RunResult(workdir, sum(r.step for r in results), results[-1].epoch, history, val)


def main(argv: list[str] | None = None) -> RunResult:
    """CLI entry point (train.py and the hrg-train console script): config, runtime, train."""
    configure_xla()  # before the first jax computation: this process's XLA flags (hrg_jax.runtime)
    use_compile_cache()  # a second call loads its programs instead of compiling them
    cfg = parse_args(argv)
    distributed.initialize()  # several processes: docs/DISTRIBUTED.md (no-op otherwise)
    return train(cfg)
