"""XLA:CPU settings made before jax starts: which library runs the convolutions on this CPU
(``route_convolutions``) and virtual CPU devices, set by every entry point through
``configure_xla`` (importing hrg_jax changes nothing); the compile cache for the simulator's
CLIs; the oneDNN flags of the bfloat16 path (docs/PERFORMANCE.md); and which precision suits
this platform (``resolve_precision``).

`--xla_cpu_use_onednn=true --xla_cpu_experimental_onednn_fusion_type=LIBRARY_FUSION_TYPE_DOT`
hands XLA's dots to oneDNN, which runs bfloat16 dots on the CPU's matrix unit (AMX) where it
has one; the bfloat16 models lower every convolution to such a dot
(hrg_jax/models/conv_ops.py). Without the flags a bfloat16 dot runs on XLA's float32 dot
emitter, several times slower.

They are not on by default: XLA's persistent compilation cache cannot store a program that
contains a oneDNN fusion (jax 0.12: "ToProto is not implemented for thunk kind:
onednn-fusion"), so with them every float32 program with a dot (the simulator, the metric)
would be compiled afresh in every process. The entry points turn them on for
`--precision bfloat16`; a library user calls `enable_onednn()` before the first jax
computation (XLA reads XLA_FLAGS once, when its CPU backend starts).
"""
from __future__ import annotations

import logging
import os
import sys
from pathlib import Path
from typing import Any

from hrg_jax.machine import eigen_convolutions_faster, fast_bfloat16

PRECISION_CHOICES = ("auto", "float32", "bfloat16")
ONEDNN_FLAGS = ("--xla_cpu_use_onednn=true", "--xla_cpu_experimental_onednn_fusion_type=LIBRARY_FUSION_TYPE_DOT")

log = logging.getLogger("hrg_jax")

# XLA:CPU hands its convolutions to YNNPACK by default. On a CPU without AVX-512 (AVX2 only)
# XLA's Eigen convolutions ran HRG-Net faster in alternating runs (GG-CNN a little slower); with
# AVX-512 they moved within noise, so XLA's default stays there (docs/PERFORMANCE.md, item 11;
# `machine.eigen_convolutions_faster`).
EIGEN_CONVOLUTIONS = "--xla_cpu_experimental_ynn_fusion_type=-LIBRARY_FUSION_TYPE_INDIVIDUAL_CONVOLUTION"
def eigen_convolutions_in_effect() -> bool:
    """Whether this process's XLA_FLAGS take XLA:CPU's convolutions away from YNNPACK (to Eigen)."""
    return "-LIBRARY_FUSION_TYPE_INDIVIDUAL_CONVOLUTION" in os.environ.get("XLA_FLAGS", "")


def bits_record() -> dict[str, bool]:
    """What besides a config changes a result's bits on this machine: the convolution library XLA
    uses (docs/PERFORMANCE.md). Grids, cv folds and zoo cards keep it beside their results."""
    return {"eigen_convolutions": eigen_convolutions_in_effect()}


def bits_differ(record: dict[str, Any]) -> list[str]:
    """The keys of bits_record() on which RECORD (a stored one; a missing key counts as different)
    disagrees with this process."""
    return [k for k, v in bits_record().items() if record.get(k) != v]


def bits_difference(record: dict[str, Any]) -> str:
    """bits_differ(RECORD) in words ("" when none): "key=stored (this process: now)", each key."""
    now = bits_record()
    return ", ".join(f"{k}={record.get(k)} (this process: {now[k]})" for k in bits_differ(record))


def kernel_gradient_form() -> str:
    """The convolutions' kernel-gradient form for this process (hrg_jax.models.conv_ops.kernel_gradients):
    "xla" (XLA's own for wide k x k convs, 2-4x faster there) under Eigen's convolutions, else
    "product". Entry points that take gradients pass it on; the models never read the flags."""
    return "xla" if eigen_convolutions_in_effect() else "product"


def route_convolutions() -> bool:
    """Append EIGEN_CONVOLUTIONS to XLA_FLAGS where `eigen_convolutions_faster` says so, before jax
    starts its backends; True if appended. Left alone when XLA_FLAGS already chooses YNNPACK's
    fusions (any --xla_cpu_experimental_ynn_fusion_type), when HRG_JAX_XLA_DEFAULTS=0, or once
    the backends run (XLA reads XLA_FLAGS once)."""
    flags = os.environ.get("XLA_FLAGS", "")
    if os.environ.get("HRG_JAX_XLA_DEFAULTS") == "0" or "ynn_fusion_type" in flags or not eigen_convolutions_faster()[0]:
        return False
    if _backends_started():
        return False
    os.environ["XLA_FLAGS"] = " ".join(filter(None, [flags, EIGEN_CONVOLUTIONS]))
    return True


def configure_xla(devices: int = 0) -> list[str]:
    """Every XLA flag hrg-jax's entry points set for their process, in one place; call it before
    the first jax computation (XLA reads XLA_FLAGS once, when its backends start). The
    convolution library that is faster on this CPU (``route_convolutions``) and, with
    ``devices`` > 0, that many virtual CPU devices. Importing hrg_jax sets nothing: a library
    user calls this to run the programs (and get the bits) the command lines do. Returns the
    flags appended."""
    before = os.environ.get("XLA_FLAGS", "").split()
    route_convolutions()
    flags = os.environ.get("XLA_FLAGS", "")
    if devices > 0 and "jax" not in sys.modules:  # once jax is imported, its device count may be read
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={devices}".strip()
    return os.environ.get("XLA_FLAGS", "").split()[len(before):]


def _backends_started() -> bool:
    if "jax" not in sys.modules:
        return False
    from jax._src import xla_bridge

    return xla_bridge.backends_are_initialized()


def default_cache_dir() -> Path:
    """The command lines' persistent compilation cache: $XDG_CACHE_HOME (else ~/.cache)/hrg-jax/jax.
    One folder is safe across versions: jax keys each program by its jax and jaxlib versions, the
    backend and the XLA flags, so another version compiles afresh beside the old entries."""
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "hrg-jax" / "jax"


def use_compile_cache() -> str | None:
    """Turn on jax's persistent compilation cache for this process, so a second call of a command
    line loads its programs instead of compiling them: JAX_COMPILATION_CACHE_DIR when set (jax
    reads it), else ``default_cache_dir()``; HRG_JAX_COMPILE_CACHE=0 turns it off. Programs that
    compile in under 0.5 s are kept too (jax's default keeps only those over 1 s). Returns the
    folder in use, or None."""
    if os.environ.get("HRG_JAX_COMPILE_CACHE") == "0":
        return None
    import jax

    folder = os.environ.get("JAX_COMPILATION_CACHE_DIR") or jax.config.jax_compilation_cache_dir
    if not folder:
        folder = str(default_cache_dir())
        jax.config.update("jax_compilation_cache_dir", folder)
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return folder


def onednn_in_effect() -> bool:
    """Whether this process's XLA_FLAGS hand dots to oneDNN."""
    return "onednn_fusion_type=LIBRARY_FUSION_TYPE_DOT" in os.environ.get("XLA_FLAGS", "")


def enable_onednn() -> bool:
    """Append the oneDNN flags to XLA_FLAGS if jax has not started its backends yet; True if
    they are in effect (already set, or set now). Logs a warning when it is too late."""
    if onednn_in_effect():
        return True
    from jax._src import xla_bridge

    if xla_bridge.backends_are_initialized():
        log.warning("jax already started its backends: XLA_FLAGS %s cannot take effect in this process; "
                    "bfloat16 models will run several times slower (set XLA_FLAGS before starting, or call "
                    "hrg_jax.runtime.enable_onednn() before the first jax computation)", " ".join(ONEDNN_FLAGS))
        return False
    os.environ["XLA_FLAGS"] = " ".join(filter(None, [os.environ.get("XLA_FLAGS", ""), *ONEDNN_FLAGS]))
    return True


def enable_onednn_for(precision: str) -> bool:
    """``enable_onednn()`` where the requested ``precision`` (auto, float32, bfloat16) runs
    bfloat16 on this machine (choose_precision); the entry points call it with their
    ``--precision`` before the first jax computation. True if oneDNN is then in effect."""
    return choose_precision(precision)[0] == "bfloat16" and enable_onednn()


def setup_cpu_jax(devices: int) -> None:
    """The simulator's process settings: a persistent compile cache, offscreen rendering and
    ``configure_xla(devices)`` (0: XLA's default device count), set in the environment before
    jax starts (they have no effect once it has)."""
    cache = Path(os.environ.get("JAX_COMPILATION_CACHE_DIR", Path(__file__).resolve().parents[1] / ".cache" / "jax"))
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(cache)
    os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering for --render
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
    configure_xla(devices)


_ACCELERATOR_PLUGINS = ("jax_cuda12_plugin", "jax_cuda13_plugin", "jax_rocm60_plugin", "jax_rocm7_plugin", "libtpu")


def jax_platform() -> str:
    """The platform jax computes on (cpu, gpu, tpu), without starting its backends where that can
    be told: the started backend's, else the first of JAX_PLATFORMS, else cpu when no accelerator
    plugin is installed; only then are the backends started to ask."""
    import importlib.util

    if "jax" in sys.modules:
        from jax._src import xla_bridge

        if xla_bridge.backends_are_initialized():
            import jax

            return jax.default_backend()
    first = os.environ.get("JAX_PLATFORMS", "").split(",")[0].strip().lower()
    if first:
        return {"cuda": "gpu", "rocm": "gpu"}.get(first, first)
    if not any(importlib.util.find_spec(m) is not None for m in _ACCELERATOR_PLUGINS):
        return "cpu"
    import jax

    return jax.default_backend()


def choose_precision(precision: str) -> tuple[str, str, bool]:
    """(float32 | bfloat16, the reason, whether it will run slower than float32) for a requested
    precision, without logging. ``auto``: on a CPU, bfloat16 where it has a fast bfloat16 path
    (AMX or AVX512-BF16, not capped by XLA_FLAGS or ONEDNN_MAX_CPU_ISA), else float32 (on an
    AVX2-only CPU bfloat16 runs slower, docs/PERFORMANCE.md "The bfloat16 path"); on
    another platform (a GPU) float32, whose figures are the ones measured: the host CPU's flags
    say nothing there."""
    if precision not in PRECISION_CHOICES:
        raise ValueError(f"precision must be one of {PRECISION_CHOICES}, got {precision!r}")
    platform = jax_platform()
    if platform != "cpu":
        if precision == "auto":
            return "float32", f"auto: JAX platform {platform} (the CPU's bfloat16 flags do not apply)", False
        return precision, f"requested (JAX platform {platform})", False
    fast, why = fast_bfloat16()
    if precision == "auto":
        chosen = "bfloat16" if fast else "float32"
        return chosen, f"auto: {why}" + ("" if fast else " (bfloat16 would run slower than float32)"), False
    if precision == "bfloat16" and not fast:
        return precision, f"requested; {why}: slower than float32 here", True
    return precision, f"requested ({why})", False


def resolve_precision(precision: str) -> tuple[str, str]:
    """``choose_precision``'s (precision, reason), logged: the choice of ``auto``, or a warning
    for an explicit bfloat16 that will run slower than float32."""
    chosen, reason, slower = choose_precision(precision)
    if slower:
        log.warning("--precision bfloat16 on a CPU without a fast bfloat16 path (%s): it will run slower "
                    "than float32; --precision auto picks float32 here", reason)
    elif precision == "auto":
        log.info("precision %s (%s)", chosen, reason)
    return chosen, reason
