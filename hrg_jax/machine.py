"""What machine a figure was measured on: CPU model, cores and the instruction-set extensions
that change speed by several times here (AVX2, AVX-512, AVX512-BF16, AMX).

Speed and even the last bits of a trained model differ between CPUs, so every benchmark prints
``machine_line()`` in its header and stores ``machine()`` in its JSON. Read from
/proc/cpuinfo (Linux); elsewhere the flags are unknown (None). No jax import.
"""
from __future__ import annotations

import os
import platform
from functools import lru_cache
from pathlib import Path
from typing import Any

# The extensions that matter for this project's speed, and the cpuinfo flags that show them.
ISA_FLAGS: dict[str, tuple[str, ...]] = {
    "avx2": ("avx2",),
    "avx512": ("avx512f",),
    "avx512_bf16": ("avx512_bf16",),
    "amx": ("amx_bf16", "amx_tile"),
}


@lru_cache(maxsize=1)
def _cpuinfo() -> tuple[str, frozenset[str] | None]:
    """(model name, flags) of the first CPU in /proc/cpuinfo; flags None where unreadable."""
    path = Path("/proc/cpuinfo")
    model, flags = platform.processor() or platform.machine() or "unknown", None
    try:
        text = path.read_text()
    except OSError:
        return model, None
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "model name" and model in ("unknown", platform.processor(), platform.machine()):
            model = value.strip()
        elif key in ("flags", "Features") and flags is None:
            flags = frozenset(value.split())
    return model, flags


def isa() -> dict[str, bool | None]:
    """Which of ISA_FLAGS' extensions this CPU has (None: unknown on this OS)."""
    _, flags = _cpuinfo()
    return {name: (None if flags is None else all(f in flags for f in need)) for name, need in ISA_FLAGS.items()}


def machine() -> dict[str, Any]:
    """JSON-friendly description: cpu model, cores, ISA extensions, and the XLA/oneDNN caps in effect."""
    model, _ = _cpuinfo()
    caps = {k: os.environ[k] for k in ("XLA_FLAGS", "ONEDNN_MAX_CPU_ISA") if os.environ.get(k)}
    return {"cpu": model, "cores": os.cpu_count(), "isa": isa(), "arch": platform.machine(), **caps}


def machine_line() -> str:
    """One line for a benchmark's header, e.g. 'CPU: AMD EPYC, 2 cores; AVX2 yes, AVX-512 no, ...'."""
    m = machine()
    names = {"avx2": "AVX2", "avx512": "AVX-512", "avx512_bf16": "AVX512-BF16", "amx": "AMX"}
    flags = ", ".join(f"{names[k]} {'?' if v is None else 'yes' if v else 'no'}" for k, v in m["isa"].items())
    caps = "".join(f"; {k}={m[k]}" for k in ("XLA_FLAGS", "ONEDNN_MAX_CPU_ISA") if k in m)
    return f"CPU: {m['cpu']}, {m['cores']} cores; {flags}{caps}"


# XLA_FLAGS --xla_cpu_max_isa and ONEDNN_MAX_CPU_ISA values that still allow a fast bfloat16 dot.
_BF16_CAPS = ("BF16", "AMX", "DEFAULT", "ALL")


def xla_isa_cap() -> str | None:
    """The value of XLA_FLAGS' --xla_cpu_max_isa (upper case), or None."""
    for word in os.environ.get("XLA_FLAGS", "").split():
        if word.startswith("--xla_cpu_max_isa="):
            return word.split("=", 1)[1].upper()
    return None


def bf16_cap() -> str | None:
    """The instruction-set cap (XLA_FLAGS --xla_cpu_max_isa, ONEDNN_MAX_CPU_ISA) that rules out a
    fast bfloat16 path, or None."""
    xla = xla_isa_cap()
    if xla is not None and not any(c in xla for c in _BF16_CAPS):
        return f"XLA_FLAGS --xla_cpu_max_isa={xla}"
    onednn = os.environ.get("ONEDNN_MAX_CPU_ISA", "").upper()
    if onednn and not any(c in onednn for c in _BF16_CAPS):
        return f"ONEDNN_MAX_CPU_ISA={onednn}"
    return None


def fast_bfloat16() -> tuple[bool, str]:
    """(whether bfloat16 dots run fast here, why): AMX or AVX512-BF16 present and not capped."""
    flags, cap = isa(), bf16_cap()
    have = [name for key, name in (("amx", "AMX"), ("avx512_bf16", "AVX512-BF16")) if flags.get(key)]
    model = _cpuinfo()[0]
    if not have:
        unknown = all(flags.get(k) is None for k in ("amx", "avx512_bf16"))
        return False, (f"{model}: CPU flags unknown" if unknown else f"{model} has neither AMX nor AVX512-BF16")
    if cap:
        return False, f"{model} has {' and '.join(have)}, but {cap} caps the instruction set below it"
    return True, f"{model} has {' and '.join(have)}"


# --xla_cpu_max_isa values below AVX-512.
_BELOW_AVX512 = ("SSE4_2", "AVX", "AVX2")


def eigen_convolutions_faster() -> tuple[bool, str]:
    """(whether XLA's Eigen convolutions beat YNNPACK's here, why): no AVX-512 in the CPU's
    flags, or --xla_cpu_max_isa capped below it (docs/PERFORMANCE.md item 11). Unknown flags:
    False (XLA's default)."""
    cap = xla_isa_cap()
    if cap in _BELOW_AVX512:
        return True, f"XLA_FLAGS --xla_cpu_max_isa={cap}"
    avx512 = isa()["avx512"]
    if avx512 is None:
        return False, "CPU flags unknown"
    return (not avx512), ("AVX-512" if avx512 else "no AVX-512")
