"""From a TrainConfig to loaders: dataset choice, split, built-in data cache, batch loaders."""
from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from hrg_jax import distributed
from hrg_jax.config import TrainConfig
from hrg_jax.data import Loader, build_dataset, synthetic
from hrg_jax.world.scene_config import SceneConfig, kinds_from_spec

log = logging.getLogger("hrg_jax.pipeline")


def synthetic_dir(cfg: TrainConfig, workdir: Path, generate: bool = True) -> Path:
    """The built-in dataset of this config, generated (with a progress bar) and cached if absent.

    `--data-dir` with synthetic data: a generated set (it holds synthetic.json) or a cache root
    shared by several runs; without it the cache is `WORKDIR/data`. ``generate=False``: only
    where it is (or would be) cached.
    """
    if cfg.data_dir and (Path(cfg.data_dir) / "synthetic.json").is_file():
        return Path(cfg.data_dir)
    root = Path(cfg.data_dir) if cfg.data_dir else workdir / "data"
    kinds = kinds_from_spec(cfg.synthetic_kinds, cfg.synthetic_meshes)
    render = synthetic.RenderConfig(size=cfg.synthetic_size, rgb=cfg.synthetic_rgb,
                                    height=(cfg.synthetic_height_min, cfg.synthetic_height_max),
                                    tilt_deg=(0.0, cfg.synthetic_tilt_max), label_margin=cfg.synthetic_label_margin,
                                    fovy_deg=(cfg.synthetic_fovy_min, cfg.synthetic_fovy_max),
                                    scale=(1e-3 * cfg.synthetic_scale_min_mm, 1e-3 * cfg.synthetic_scale_max_mm)
                                    if cfg.synthetic_scale_min_mm > 0 else None)
    sc = SceneConfig(max_objects=cfg.synthetic_objects, kinds=kinds, mesh_dir=cfg.synthetic_meshes)
    if cfg.synthetic_mesh_scale == "file":  # the meshes' own size (metres), not drawn
        sc = dataclasses.replace(sc, mesh_size=None)
    if cfg.synthetic_min_size_mm > 0:  # thinner and flatter objects: lower bounds only, the upper ones kept
        size = 1e-3 * cfg.synthetic_min_size_mm
        sc = dataclasses.replace(sc, half_height=(size / 2, sc.half_height[1]), radius=(size / 2, sc.radius[1]),
                                 thickness=(size, sc.thickness[1]), irregular_height=(size, sc.irregular_height[1]))
    if cfg.synthetic_tall_mm > 0:  # taller objects: upper bounds only, the lower ones kept
        tall = 1e-3 * cfg.synthetic_tall_mm
        sc = dataclasses.replace(sc, half_height=(sc.half_height[0], tall / 2),
                                 irregular_height=(sc.irregular_height[0], tall))
    if cfg.synthetic_max_height_mm > 0:
        sc = dataclasses.replace(sc, max_height=1e-3 * cfg.synthetic_max_height_mm)
    if not generate:
        return synthetic.cache_path(root, cfg.synthetic_num, cfg.synthetic_seed, render, sc)
    return synthetic.ensure(root, cfg.synthetic_num, cfg.synthetic_seed, render, sc)


def make_datasets(cfg: TrainConfig, workdir: Path) -> tuple[object, object]:
    """(train, validation) GraspDatasets of the config (docs/FACTS.md §3 splits)."""
    data_dir = synthetic_dir(cfg, workdir) if cfg.dataset == "synthetic" else cfg.data_dir
    kind = "jacquard" if cfg.dataset == "synthetic" else cfg.dataset  # built-in data is in Jacquard format
    depth = cfg.depth
    if cfg.dataset == "synthetic":  # the sensor model's depth is written as Jacquard's stereo depth
        depth = "stereo" if cfg.synthetic_depth == "noisy" else "perfect"
    return build_dataset(kind, data_dir, input_mode=cfg.input, output_size=cfg.image_size, depth=depth,
                         crop=cfg.crop, crop_size=cfg.crop_size or None, split=cfg.split, fold=cfg.fold,
                         seed=cfg.seed, skip_bad=cfg.skip_bad, augment=cfg.augment, level_depth=cfg.level_depth)


SUBSET_STREAM = 7  # the subset's own stream of the run's seed (the loaders use 0 and 1)


def train_subset(indices: np.ndarray, n: int, seed: int) -> np.ndarray:
    """The first `n` of one permutation of `indices` drawn from `seed` (so a smaller subset of a
    seed lies inside every larger one), tiled to `len(indices)` entries: an epoch of the subset
    has as many steps as an epoch of the whole set. `n` = 0 or >= len: `indices` unchanged."""
    indices = np.asarray(indices)
    if not 0 < n < len(indices):
        return indices
    rng = np.random.default_rng(np.random.SeedSequence([seed, SUBSET_STREAM]))
    chosen = indices[rng.permutation(len(indices))[:n]]
    return np.resize(chosen, len(indices))


def make_loaders(cfg: TrainConfig, workdir: Path) -> tuple[Loader, Loader]:
    """Training loader (shuffled, augmented, seeded) and validation loader (fixed, unaugmented);
    with ``train_images`` the training loader reads that seeded subset (``train_subset``)."""
    train_ds, val_ds = make_datasets(cfg, workdir)
    if cfg.train_images:
        n_all = len(train_ds)
        train_ds.indices = train_subset(train_ds.indices, cfg.train_images, cfg.seed)
        log.info("train: a seeded subset of %d of the %d training samples", min(cfg.train_images, n_all), n_all)
    log.info("train: %d samples, validation: %d samples (%s)", len(train_ds), len(val_ds), train_ds.meta)
    train = Loader(train_ds, cfg.batch_size, seed=cfg.seed, train=True, num_workers=cfg.num_workers,
                   max_grasps=cfg.max_grasps, width_scale=cfg.width_scale,
                  q_target=cfg.q_target)
    val = Loader(val_ds, cfg.batch_size, seed=cfg.seed, train=False, num_workers=cfg.num_workers,
                 drop_last=False, max_grasps=cfg.max_grasps, width_scale=cfg.width_scale,
                  q_target=cfg.q_target)
    return train, val


def make_split_loader(cfg: TrainConfig, workdir: Path, split: str, batch_size: int) -> Loader:
    """An unaugmented loader over the `val`, `train` or `all` samples of the config's dataset."""
    train_ds, val_ds = make_datasets(cfg, workdir)
    if split == "all":
        val_ds.indices = np.concatenate([train_ds.indices, val_ds.indices])
    ds = {"val": val_ds, "train": train_ds, "all": val_ds}[split]
    return Loader(ds, batch_size, seed=cfg.seed, train=False, num_workers=cfg.num_workers, drop_last=False,
                  max_grasps=cfg.max_grasps, width_scale=cfg.width_scale,
                  q_target=cfg.q_target)


def training_pixel_scale(loader: Loader) -> float | None:
    """Median metres per input pixel of a built-in training set (from its synthetic.json), else None."""
    return _pixel_scale(Path(loader.dataset.meta.get("data_dir", "")), loader.dataset.output_size)


def config_pixel_scale(cfg: TrainConfig, workdir: Path) -> float | None:
    """The same for a run's config, read from its cached built-in set (None if absent or real data):
    what a checkpoint of a run not exported yet was trained at."""
    if cfg.dataset != "synthetic":
        return None
    return _pixel_scale(synthetic_dir(cfg, workdir, generate=False), cfg.image_size)


def _pixel_scale(data_dir: Path, output_size: int) -> float | None:
    import json

    meta = data_dir / "synthetic.json"
    if not meta.is_file():
        return None
    info = json.loads(meta.read_text())
    scale = info.get("m_per_px")
    # m/px of the written images; inputs are the whole image resized to output_size.
    return None if not scale else scale["median"] * info["render"]["size"] / output_size


def write_bad_log(out_dir: Path, *loaders: Any) -> list[dict]:
    """WORKDIR/bad_samples.json: every sample or line skipped under --skip-bad (scan and run);
    returns them as {file, line, reason} (empty and no file when nothing was skipped)."""
    entries: dict[tuple, dict] = {}
    for loader in loaders:
        bad = getattr(getattr(getattr(loader, "dataset", None), "source", None), "bad", None)
        for e in (bad.summary() if bad is not None else []):
            entries[(e["file"], e["line"])] = e
    if entries and distributed.is_main():  # one writer when several processes share the workdir
        (out_dir / "bad_samples.json").write_text(json.dumps(list(entries.values()), indent=1) + "\n")
    return list(entries.values())
