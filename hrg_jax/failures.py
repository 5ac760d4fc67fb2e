"""Why each top-1 grasp failed: per-image failure modes for ``evaluate.py --failures``.

A wrong image falls in the first category that describes it (docs/DATA.md):

- ``no grasp``: no peak of Q above the decoder's threshold;
- ``off the labels``: the grasp overlaps no labelled rectangle (another object, the table's
  edge, the background);
- ``wrong angle``: it overlaps a label by IoU > 0.25, but every such label is more than 30°
  away;
- ``too narrow`` / ``too wide``: its opening is under 0.7x / over 1.4x that of the label it
  overlaps most, which then has IoU <= 0.25;
- ``misplaced``: it overlaps labels, at about their opening, but too little.
"""
from __future__ import annotations

import math
from collections import Counter
from typing import Any

import numpy as np

from hrg_jax.metrics import angle_difference, rect_iou

CATEGORIES = ("correct", "no grasp", "off the labels", "wrong angle", "too narrow", "too wide", "misplaced")
NARROW, WIDE = 0.7, 1.4


def classify(pred: np.ndarray, pred_valid: bool, grasps: np.ndarray, grasps_valid: np.ndarray,
             correct: bool) -> dict[str, Any]:
    """Category and measurements of one image's top-1 grasp ``pred [5]`` against its labels."""
    labels = np.asarray(grasps)[np.asarray(grasps_valid, bool)]
    row: dict[str, Any] = {"category": "correct" if correct else "no grasp", "best_iou": math.nan,
                           "angle_deg": math.nan, "opening_ratio": math.nan}
    if not pred_valid:
        return row
    if not len(labels):
        row["category"] = "correct" if correct else "off the labels"
        return row
    iou = np.asarray(rect_iou(pred[None], labels))
    angle = np.degrees(np.asarray(angle_difference(pred[2], labels[:, 2])))
    best = int(np.argmax(iou))
    row.update(best_iou=float(iou[best]), angle_deg=float(angle[best]),
               opening_ratio=float(pred[3] / labels[best, 3]))
    if correct:
        return row
    if iou[best] <= 0:
        row["category"] = "off the labels"
    elif iou[best] > 0.25:
        row["category"] = "wrong angle"
    elif row["opening_ratio"] < NARROW:
        row["category"] = "too narrow"
    elif row["opening_ratio"] > WIDE:
        row["category"] = "too wide"
    else:
        row["category"] = "misplaced"
    return row


def failure_rows(pred: np.ndarray, pred_valid: np.ndarray, grasps: np.ndarray, grasps_valid: np.ndarray,
                 correct: np.ndarray, q_max: np.ndarray, first: int = 0) -> list[dict[str, Any]]:
    """One row per image of a batch (top-1 ``pred [N, 5]``, labels ``[N, G, 5]``), numbered from ``first``."""
    return [{"image": first + i, **classify(pred[i], bool(pred_valid[i]), grasps[i], grasps_valid[i], bool(correct[i])),
             "q_max": float(q_max[i])} for i in range(len(pred))]


def counts(rows: list[dict[str, Any]]) -> dict[str, int]:
    """Images per category, every category named (zeros included)."""
    c = Counter(r["category"] for r in rows)
    return {k: int(c.get(k, 0)) for k in CATEGORIES}
