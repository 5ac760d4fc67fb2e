"""Model registry: builders registered by name, `get`, allocation-free `param_count` and
`multiply_adds`."""
from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

Builder = Callable[..., nn.Module]
C = TypeVar("C")

_REGISTRY: dict[str, Builder] = {}


def register(name: str) -> Callable[[Builder], Builder]:
    """Decorator: register `builder(input_channels, **overrides) -> nn.Module` under `name`."""

    def wrap(builder: Builder) -> Builder:
        if name in _REGISTRY:
            raise ValueError(f"model {name!r} is already registered")
        _REGISTRY[name] = builder
        return builder

    return wrap


def names() -> list[str]:
    """Registered model names, sorted."""
    return sorted(_REGISTRY)


def get(name: str, input_channels: int = 4, **overrides: Any) -> nn.Module:
    """Build the registered model `name` for `input_channels` (1, 3 or 4) with config overrides."""
    if name not in _REGISTRY:
        raise KeyError(f"unknown model {name!r}; registered models: {', '.join(names())}")
    if input_channels not in (1, 3, 4):
        raise ValueError(f"{name}: input_channels must be 1 (depth), 3 (RGB) or 4 (RGB-D), got {input_channels}")
    return _REGISTRY[name](input_channels, **overrides)


def make_config(cls: type[C], base: C, overrides: Mapping[str, Any], model: str) -> C:
    """`base` with `overrides` applied; lists become tuples (JSON); unknown fields fail clearly."""
    fields = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    bad = sorted(set(overrides) - fields)
    if bad:
        raise ValueError(f"{model}: unknown override(s) {bad}; valid overrides: {sorted(fields)}")
    clean = {k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()}
    return dataclasses.replace(base, **clean)  # type: ignore[type-var]


def abstract_variables(module: nn.Module, input_channels: int, image_size: int = 64) -> Any:
    """Shapes and dtypes of `module.init`'s variables, computed without allocating them. Traced
    once a process per (module, channels, size): a trace of HRG-Net's init takes 0.3-0.7 s, and
    loading, checking and restoring a model each asked for it again. Each call gets its own
    containers (the shape leaves are immutable)."""
    try:
        hash(module)
    except TypeError:  # a module with an unhashable field: traced every time
        return _abstract_variables(module, input_channels, image_size)
    return jax.tree_util.tree_map(lambda s: s, _cached_abstract_variables(module, input_channels, image_size))


def _abstract_variables(module: nn.Module, input_channels: int, image_size: int) -> Any:
    x = jax.ShapeDtypeStruct((1, image_size, image_size, input_channels), jnp.float32)
    return jax.eval_shape(lambda x: module.init(jax.random.key(0), x, train=False), x)


_cached_abstract_variables = functools.lru_cache(maxsize=64)(_abstract_variables)


def count(tree: Any) -> int:
    """Number of scalars in a pytree of arrays or shape structs."""
    return int(sum(np.prod(a.shape, dtype=np.int64) for a in jax.tree_util.tree_leaves(tree)))


def param_count(name: str, input_channels: int = 4, **overrides: Any) -> int:
    """Learnable parameters of a registered model (BatchNorm statistics excluded), no allocation."""
    module = get(name, input_channels=input_channels, **overrides)
    return count(abstract_variables(module, input_channels)["params"])


def multiply_adds(name: str, input_channels: int = 4, image_size: int = 224, **overrides: Any) -> int:
    """Multiply-adds of one forward pass on one image_size x image_size image (evaluation mode):
    half of XLA's floating-point operation count of the lowered program, which counts a
    convolution's multiply and add as two; nothing is compiled or allocated."""
    module = get(name, input_channels=input_channels, **overrides)
    variables = abstract_variables(module, input_channels, image_size)
    x = jax.ShapeDtypeStruct((1, image_size, image_size, input_channels), jnp.float32)
    cost = jax.jit(lambda v, x: module.apply(v, x, train=False)).lower(variables, x).cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost  # older jax: one dict per device
    return int(round(float(cost["flops"]) / 2))
