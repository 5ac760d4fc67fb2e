"""An ensemble of grasp networks as one model: every member sees the same image and the four
output maps are averaged (Q and the opening as they are, the angle through its cos 2θ and
sin 2θ maps, as hrg_jax.tta averages turned copies).

Registered as ``ensemble`` with the override ``members``: a list of {"model", "overrides"}
(any registered models of the same input; their maps must have one size). The members'
variables sit under ``nets_0``, ``nets_1``, ... (``member_name``) of "params" and "batch_stats", so an
ensemble is saved, loaded, shipped, evaluated and served like any other model. Training one:
``--ensemble N`` (hrg_jax.train: N members, seeds seed..seed+N-1; docs/RESULTS.md).
"""
from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from hrg_jax.models.layers import HEADS, Dtype
from hrg_jax.models.registry import get, register

Array = jax.Array


class Ensemble(nn.Module):
    """The mean of the members' maps. ``members``: (name, JSON overrides) pairs."""

    input_channels: int
    members: tuple[tuple[str, str], ...]
    dtype: Dtype | None = None

    def setup(self) -> None:
        extra = {} if self.dtype is None else {"dtype": self.dtype}
        self.nets = [get(name, input_channels=self.input_channels, **json.loads(overrides), **extra)
                     for name, overrides in self.members]

    def __call__(self, x: Array, train: bool = False) -> dict[str, Array]:
        outs = [net(x, train) for net in self.nets]
        shapes = {tuple(o["pos"].shape) for o in outs}
        if len(shapes) > 1:
            raise ValueError(f"ensemble: the members' maps differ in size {sorted(shapes)} for input {x.shape}")
        return {k: jnp.mean(jnp.stack([o[k] for o in outs]), axis=0) for k in HEADS}


def member_specs(members: Sequence[Mapping[str, Any]]) -> tuple[tuple[str, str], ...]:
    """``[{"model", "overrides"}]`` -> the module's hashable (name, JSON overrides) pairs."""
    if len(members) < 2:
        raise ValueError(f"ensemble: give at least 2 members, got {len(members)}")
    out = []
    for i, m in enumerate(members):
        if set(m) - {"model", "overrides"} or "model" not in m:
            raise ValueError(f"ensemble member {i}: expected {{'model', 'overrides'}}, got keys {sorted(m)}")
        if m["model"] == "ensemble":
            raise ValueError(f"ensemble member {i}: an ensemble cannot be a member (list its members instead)")
        out.append((str(m["model"]), json.dumps(dict(m.get("overrides") or {}), sort_keys=True)))
    return tuple(out)


def member_name(k: int) -> str:
    """Where member ``k``'s variables sit in the ensemble's collections."""
    return f"nets_{k}"


def combine_variables(members: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The ensemble's variables from each member's {"params", "batch_stats"} (in order)."""
    out: dict[str, Any] = {}
    for k, variables in enumerate(members):
        for collection, tree in variables.items():
            if collection == "packed":
                continue
            out.setdefault(collection, {})[member_name(k)] = tree
    return out


@register("ensemble")
def ensemble(input_channels: int, members: Sequence[Mapping[str, Any]] = (), dtype: Dtype | None = None) -> Ensemble:
    """An ensemble of ``members`` ([{"model", "overrides"}], at least two)."""
    return Ensemble(input_channels, member_specs(members), dtype)
