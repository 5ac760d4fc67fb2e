"""Deployable grasp prediction: raw depth (and RGB) in, ranked grasps out (docs/PREDICT.md).

    from hrg_jax.predict import GraspPredictor
    predictor = GraspPredictor.load("runs/quick")
    grasps = predictor(depth_m, intrinsics=(fx, fy, cx, cy), top_k=5)

Names are imported on use, so ``hrg_jax.predict.exported`` (the exported-program loader)
runs without loading the model code.
"""
from __future__ import annotations

from typing import Any

__all__ = ["GraspPredictor", "Grasp", "CameraGrasp", "Protocol", "load_exported"]


def __getattr__(name: str) -> Any:
    """Lazy public names (PEP 562)."""
    if name == "GraspPredictor":
        from hrg_jax.predict.predictor import GraspPredictor

        return GraspPredictor
    if name in ("Grasp", "CameraGrasp"):
        from hrg_jax.predict import exported

        return getattr(exported, name)
    if name == "load_exported":
        from hrg_jax.predict.exported import load

        return load
    if name == "Protocol":
        from hrg_jax.predict.core import Protocol

        return Protocol
    raise AttributeError(f"module 'hrg_jax.predict' has no attribute {name!r}")
