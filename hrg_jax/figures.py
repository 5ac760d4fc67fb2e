"""Figures of predictions as in the paper's figures: input with rectangles, Q, angle, width."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hrg_jax.grasp import rect_to_corners


def _draw(ax: Any, rects: np.ndarray, valid: np.ndarray, colour: str, lw: float) -> None:
    for r in rects[valid]:
        c = rect_to_corners(np.asarray(r, np.float64))
        ring = np.concatenate([c, c[:1]])
        ax.plot(ring[:, 1], ring[:, 0], color=colour, lw=lw)
        for jaw in (ring[1:3], ring[3:5]):  # the jaws (edges 1->2 and 3->0), thicker
            ax.plot(jaw[:, 1], jaw[:, 0], color=colour, lw=lw * 2)


def plot_maps(axes: Any, pos: np.ndarray, cos: np.ndarray, sin: np.ndarray, width: np.ndarray,
              q_title: str = "Q") -> None:
    """The Q, angle and width maps into ``axes[1:4]`` (the paper's figure layout); no ticks anywhere."""
    axes[1].imshow(pos, cmap="jet", vmin=0, vmax=1)
    axes[1].set_title(q_title)
    axes[2].imshow(np.arctan2(sin, cos) / 2, cmap="hsv", vmin=-np.pi / 2, vmax=np.pi / 2)
    axes[2].set_title("angle")
    axes[3].imshow(width, cmap="jet", vmin=0, vmax=1)
    axes[3].set_title("width / width_scale")
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])


def save_png(fig: Any, path: Path, dpi: int) -> None:
    """Save a matplotlib figure as a 256-colour PNG (the same picture at a fraction of the bytes:
    maps and photos are noisy) and close it."""
    import io

    import matplotlib.pyplot as plt
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    fig.savefig(buf, dpi=dpi)
    plt.close(fig)
    Image.open(buf).convert("RGB").quantize(256).save(path, optimize=True)


def _shown(image: np.ndarray, input_mode: str) -> tuple[np.ndarray, str | None]:
    """What to draw of a network input: its depth channel in grey, or its RGB stretched to [0, 1]."""
    if input_mode == "d":
        return image[..., 0], "gray"
    rgb = image[..., -3:]
    return np.clip((rgb - rgb.min()) / max(np.ptp(rgb), 1e-6), 0, 1), None


def save_montage(examples: list[dict[str, np.ndarray]], titles: list[str], path: Path, input_mode: str = "d",
                 columns: int = 6) -> Path:
    """One PNG of many inputs, each with its labels (green) and top-1 grasp (red) and a title:
    the wrong images of an evaluation (``evaluate.py --montage N``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = -(-len(examples) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(2.3 * columns, 2.5 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, ex, title in zip(axes.ravel(), examples, titles):
        img, cmap = _shown(ex["image"], input_mode)
        ax.imshow(img, cmap=cmap)
        _draw(ax, ex["grasps"], ex["grasps_valid"], "lime", 0.5)
        _draw(ax, ex["pred"][:1], ex["pred_valid"][:1], "red", 1.2)
        ax.set_title(title, fontsize=6.5)
    fig.tight_layout()
    save_png(fig, path, dpi=90)
    return path


def save_figures(examples: list[dict[str, np.ndarray]], out_dir: Path, input_mode: str = "d") -> list[Path]:
    """One PNG per example: input + ground truth (green) + prediction (red), and the maps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, ex in enumerate(examples):
        fig, axes = plt.subplots(1, 4, figsize=(14, 3.8))
        img, cmap = _shown(ex["image"], input_mode)
        axes[0].imshow(img, cmap=cmap)
        _draw(axes[0], ex["grasps"], ex["grasps_valid"], "lime", 0.8)
        _draw(axes[0], ex["pred"][:1], ex["pred_valid"][:1], "red", 1.5)
        axes[0].set_title(f"input: {'correct' if ex['correct'] else 'wrong'} (top-1)")
        plot_maps(axes, ex["pos"], ex["cos"], ex["sin"], ex["width"])
        fig.tight_layout()
        path = out_dir / f"example_{i:03d}.png"
        fig.savefig(path, dpi=80)
        plt.close(fig)
        paths.append(path)
    return paths
