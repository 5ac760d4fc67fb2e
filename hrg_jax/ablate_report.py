"""The tables and plots of an ablation grid (hrg_jax.ablate): results.md/csv, accuracy.png,
curves.png, and for learning curves curve.md and curve.png."""
from __future__ import annotations

import csv
import statistics
from pathlib import Path
from typing import Any

import numpy as np

# A run whose final model finds no grasp above the decoder's threshold on this share of the
# held-out images has collapsed (its Q map stayed empty): reported as such, not averaged in.
COLLAPSED_NO_GRASP = 0.9


# The paper's ablation claims (§III-E), each as (the arm it says is better, the arm it beats),
# and HRG-Net against the other baselines of the field: the paired comparisons results.md gives
# for the arms a grid has.
CLAIMS = [("FCN+residual", "FCN"), ("U-Net", "FCN+residual"), ("HRG-Net", "U-Net"),
          ("HRG-Net", "FCN"), ("HRG-Net", "FCN+residual"), ("HRG-Net", "GR-ConvNet"), ("HRG-Net", "GG-CNN"),
          ("HRG-Net", "HRG-Net (no fusion)")]
BOOTSTRAP_DRAWS = 10_000
BOOTSTRAP_SEED = 0  # the intervals are a pure function of the runs' accuracies


def collapsed(results: dict[str, Any]) -> bool:
    """Whether an evaluation (evaluate.py's results.json) shows a collapsed run."""
    return bool(results["no_grasp_rate"] >= COLLAPSED_NO_GRASP)


def write_curve(rows: list[dict[str, Any]], pretrained: dict[str, Any], base: dict[str, Any],
                pretrain: dict[str, Any], out: Path) -> None:
    """curve.md and curve.png: accuracy against the number of real training images, from
    scratch and from the pretraining run (mean ± std over seeds), with its zero-image point."""
    groups: dict[tuple[bool, int], list[float]] = {}
    for r in rows:
        groups.setdefault((r["pretrained"], r["train_images"]), []).append(r["accuracy"])
    sizes = sorted({n for _, n in groups}, key=lambda n: n or 10**9)

    def cell(key: tuple[bool, int]) -> str:
        acc = groups.get(key)
        if not acc:
            return "–"
        std = statistics.stdev(acc) if len(acc) > 1 else 0.0
        return f"{100 * statistics.fmean(acc):.1f} ± {100 * std:.1f} % ({len(acc)})"

    lines = ["| real training images | from scratch | pretrained on built-in data |", "|---:|---|---|",
             f"| 0 | – | {100 * pretrained['accuracy']:.1f} % (1) |"]
    lines += [f"| {n or 'all'} | {cell((False, n))} | {cell((True, n))} |" for n in sizes]
    budget = ", ".join(f"{k}={v}" for k, v in sorted(base.items()))
    pre = ", ".join(f"{k}={v}" for k, v in sorted(pretrain.items()))
    (out / "curve.md").write_text(
        "# Learning curve\n\n" + "\n".join(lines) + "\n\n"
        f"Top-1 accuracy (mean ± std, number of seeds) of the final model on the same held-out split of "
        f"{rows[0]['n_images']} images. Every run has the same steps: a subset is repeated to the whole "
        f"training set's length (train_images). Budget: {budget}. Pretraining (one run, then scored on the "
        f"same split): {pre}.\n")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    full = max((r["n_train"] for r in rows if r.get("n_train")), default=None)
    xs = [n or full or 1000 for n in sizes]
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for flag, label, colour in ((False, "from scratch", "tab:grey"), (True, "pretrained on built-in data", "tab:blue")):
        pts = [(x, groups[(flag, n)]) for x, n in zip(xs, sizes) if (flag, n) in groups]
        if pts:
            ax.errorbar([x for x, _ in pts], [100 * statistics.fmean(a) for _, a in pts],
                        yerr=[100 * (statistics.stdev(a) if len(a) > 1 else 0.0) for _, a in pts],
                        marker="o", capsize=3, label=label, color=colour)
    ax.axhline(100 * pretrained["accuracy"], ls="--", color="tab:blue", lw=1, label="built-in data only (0 real)")
    ax.set_xscale("log")
    ax.set_xticks(xs, [str(n) if n else (f"all ({full})" if full else "all") for n in sizes])
    ax.set_xlabel("real training images")
    ax.set_ylabel("held-out accuracy (%)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "curve.png", dpi=100)
    plt.close(fig)


def paired(rows: list[dict[str, Any]], better: str, worse: str, mode: str) -> dict[str, Any] | None:
    """Paired accuracy differences `better` minus `worse` (input `mode`) over the (seed, fold)
    units both arms ran and neither collapsed: mean, a 95% percentile-bootstrap interval of the
    mean (the units resampled with replacement), the sign count and a verdict. None when the
    grid lacks either arm."""
    def by_unit(arm: str) -> dict[tuple[Any, Any], dict[str, Any]]:
        return {(r["seed"], r.get("fold", "")): r for r in rows if r["arm"] == arm and r["input"] == mode}

    a, b = by_unit(better), by_unit(worse)
    if not a or not b:
        return None
    units = sorted(set(a) & set(b), key=str)
    kept = [u for u in units if not a[u].get("collapsed") and not b[u].get("collapsed")]
    diffs = np.array([a[u]["accuracy"] - b[u]["accuracy"] for u in kept], np.float64)
    out: dict[str, Any] = {"better": better, "worse": worse, "input": mode, "pairs": len(kept),
                           "dropped": len(units) - len(kept), "wins": int((diffs > 0).sum()),
                           "ties": int((diffs == 0).sum()), "losses": int((diffs < 0).sum())}
    if len(kept) < 2:
        return {**out, "mean": float(diffs.mean()) if len(kept) else float("nan"), "low": float("nan"),
                "high": float("nan"), "verdict": "too few pairs"}
    draws = np.random.default_rng(BOOTSTRAP_SEED).integers(0, len(kept), (BOOTSTRAP_DRAWS, len(kept)))
    low, high = np.percentile(diffs[draws].mean(axis=1), [2.5, 97.5])
    verdict = ("agrees" if low > 0 else f"disagrees: {worse} better" if high < 0 else "not separated")
    return {**out, "mean": float(diffs.mean()), "low": float(low), "high": float(high), "verdict": verdict}


def comparisons(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """`paired` for every claim of CLAIMS whose two arms the grid has, per input mode."""
    modes = list(dict.fromkeys(r["input"] for r in rows))
    found = [paired(rows, better, worse, mode) for better, worse in CLAIMS for mode in modes]
    return [c for c in found if c is not None]


def comparison_lines(found: list[dict[str, Any]]) -> list[str]:
    """The markdown table of `comparisons`, differences in points."""
    lines = ["| claim (better > worse) | input | pairs | mean difference | 95% interval | better / tie / worse | verdict |",
             "|---|---|---:|---:|---|---|---|"]
    for c in found:
        dropped = f" ({c['dropped']} with a collapsed run left out)" if c["dropped"] else ""
        interval = "–" if c["low"] != c["low"] else f"{100 * c['low']:+.1f} to {100 * c['high']:+.1f}"
        lines.append(f"| {c['better']} > {c['worse']} | {c['input']} | {c['pairs']}{dropped} | {100 * c['mean']:+.1f} "
                     f"| {interval} | {c['wins']} / {c['ties']} / {c['losses']} | {c['verdict']} |")
    return lines


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Mean ± std over seeds per (arm, input), in grid order."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["arm"], r["input"]), []).append(r)
    out = []
    for (arm, mode), rs in groups.items():
        fell = [_unit(r) for r in rs if r.get("collapsed")]
        kept = [r for r in rs if not r.get("collapsed")]
        acc = [r["accuracy"] for r in kept] or [float("nan")]
        walls = [r["train_s"] for r in rs if r.get("train_s")]
        row = {"arm": arm, "input": mode, "n": len(kept), "mean": statistics.fmean(acc),
               "std": statistics.stdev(acc) if len(acc) > 1 else 0.0, "min": min(acc), "max": max(acc),
               "params": rs[0]["params"], "multiply_adds": rs[0].get("multiply_adds"),
               "head_init": rs[0].get("head_init", "torch"),
               "lr_warmup": float(rs[0].get("lr_warmup") or 0.0),
               "train_min": statistics.fmean(walls) / 60 if walls else None,
               # a fold grid: each fold's validation images once (one seed's runs)
               "n_images": sum(r["n_images"] for r in rs if r.get("fold", "") != "" and r["seed"] == rs[0]["seed"])
               or rs[0]["n_images"],
               "collapsed": fell}
        for key in (k for k in rs[0] if k.startswith("real_")):
            vals = [r[key] for r in kept] or [float("nan")]
            row[key] = (statistics.fmean(vals), statistics.stdev(vals) if len(vals) > 1 else 0.0)
        out.append(row)
    return out


def _unit(r: dict[str, Any]) -> str:
    """A run's (seed, fold) unit as results.md names it."""
    return f"{r['seed']}" if r.get("fold", "") == "" else f"{r['seed']}/fold {r['fold']}"


def write_outputs(rows: list[dict[str, Any]], base: dict[str, Any], real_sets: dict[str, tuple[str, str]],
                  out: Path) -> None:
    """results.csv, results.md and the two plots."""
    with (out / "results.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    summary = summarise(rows)
    budget = ", ".join(f"{k}={v}" for k, v in sorted(base.items()))
    real = [k for k in summary[0] if k.startswith("real_")]
    folds = any(r.get("fold", "") != "" for r in rows)
    unit = "runs (seed/fold)" if folds else "seeds"
    lines = [f"| arm | input | params | multiply-adds | heads' start | accuracy (mean ± std) | min | max | {unit} "
             f"| collapsed ({unit}) | train min per run |" + "".join(f" {k[5:]} (real, mean ± std) |" for k in real),
             "|---|---|---:|---:|---|---|---:|---:|---:|---|---:|" + "---|" * len(real)]
    for s in summary:
        fell = ", ".join(s["collapsed"]) or "–"
        macs = f"{s['multiply_adds'] / 1e6:,.0f} M" if s.get("multiply_adds") else "–"
        wall = f"{s['train_min']:.1f}" if s.get("train_min") else "–"
        start = s["head_init"] + (f", warm-up {100 * s['lr_warmup']:.0f}%" if s.get("lr_warmup") else "")
        head = f"{s['arm']} | {s['input']} | {s['params']:,} | {macs} | {start}"
        if not s["n"]:  # every run collapsed: nothing to average
            lines.append(f"| {head} | – (every run collapsed) | – | – | 0 | {fell} | {wall} |" + " – |" * len(real))
            continue
        lines.append(f"| {head} | {100 * s['mean']:.1f} ± "
                     f"{100 * s['std']:.1f} % | {100 * s['min']:.1f} | {100 * s['max']:.1f} | {s['n']} | {fell} | {wall} |"
                     + "".join(f" {100 * s[k][0]:.1f} ± {100 * s[k][1]:.1f} % |" for k in real))
    fallen = [f"{r['arm']} ({r['input']}) {_unit(r)}" for r in rows if r.get("collapsed")]
    where = (f"each run's cv validation fold (blocks of image ids it did not train on; {summary[0]['n_images']} "
             "images over the folds)" if folds else f"the same unaugmented held-out split of {summary[0]['n_images']} images")
    found = comparisons(rows)
    paired_text = ("\n\n## Paired comparisons\n\n" + "\n".join(comparison_lines(found)) + "\n\n"
                   f"Differences in points of top-1, the better-claimed arm minus the other, over the (seed, fold) "
                   f"units both ran (a unit: the same seed, data and validation images for both arms); 95% "
                   f"percentile-bootstrap interval of the mean difference ({BOOTSTRAP_DRAWS:,} resamples of the units, "
                   f"seed {BOOTSTRAP_SEED}). Verdict: agrees when the whole interval is above 0, disagrees when it is "
                   "below, not separated otherwise.") if found else ""
    text = ("# Ablation results\n\n" + "\n".join(lines) + "\n\n"
            f"Top-1 accuracy of the final model (no best-epoch selection) on {where}, exact rectangle metric; "
            f"multiply-adds of one forward pass at the runs' input size; heads' start: the head kernels' "
            f"initialisation (torch: PyTorch's random one; zero), and an arm's own learning-rate warm-up (the "
            f"share of its steps over which the rate rises from 0). Budget shared by every run: {budget}. "
            + (f"**Collapsed** (no grasp above the threshold on at least {100 * COLLAPSED_NO_GRASP:.0f}% of the "
               f"held-out images; left out of the means and the pairs): {', '.join(fallen)}." if fallen
               else "No run collapsed.")
            + (f" Real columns: the same final models on {', '.join(f'{k}={v[1]}' for k, v in real_sets.items())} "
               "(split all, the model's recorded pixel scale matched, exact metric)." if real else "")
            + paired_text + "\n")
    (out / "results.md").write_text(text)
    plot(rows, summary, out)


def plot(rows: list[dict[str, Any]], summary: list[dict[str, Any]], out: Path) -> None:
    """accuracy.png (per arm, error bars = std over seeds) and curves.png (val accuracy vs epoch)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(1.6 * len(summary) + 2, 3.6))
    labels = [f"{s['arm']}\n({s['input']})" for s in summary]
    ax.bar(range(len(summary)), [100 * s["mean"] for s in summary], yerr=[100 * s["std"] for s in summary],
           capsize=4, color="tab:blue", alpha=0.8)
    for i, s in enumerate(summary):
        pts = [100 * r["accuracy"] for r in rows if r["arm"] == s["arm"] and r["input"] == s["input"]]
        ax.scatter([i] * len(pts), pts, color="k", s=10, zorder=3)
    ax.set_xticks(range(len(summary)), labels, fontsize=8)
    ax.set_ylabel("validation accuracy (%)")
    ax.set_ylim(0, 100)
    fig.tight_layout()
    fig.savefig(out / "accuracy.png", dpi=100)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 3.6))
    for s in summary:
        curves = [_curve(Path(r["workdir"])) for r in rows if r["arm"] == s["arm"] and r["input"] == s["input"]]
        epochs = sorted(set.intersection(*[set(c) for c in curves])) if curves else []
        if epochs:
            mean = [100 * statistics.fmean(c[e] for c in curves) for e in epochs]
            ax.plot(epochs, mean, marker="o", label=f"{s['arm']} ({s['input']})")
    ax.set_xlabel("epoch")
    ax.set_ylabel("validation accuracy (%), mean over seeds")
    if ax.lines:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=100)
    plt.close(fig)


def _curve(workdir: Path) -> dict[int, float]:
    """Validation accuracy per epoch from a run's metrics.csv."""
    path = workdir / "metrics.csv"
    if not path.is_file():
        return {}
    with path.open() as f:
        return {int(r["epoch"]): float(r["val_accuracy"]) for r in csv.DictReader(f) if r["val_accuracy"]}
