"""The bfloat16 inference/training path: convolutions lowered to dots (hrg_jax/models/conv_ops.py),
packed kernels, the oneDNN flags, and accuracy against float32 (docs/PERFORMANCE.md)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hrg_jax import models, runtime
from hrg_jax.evaluate import main as evaluate_main
from hrg_jax.models import conv_ops, layers

REPO_ROOT = Path(__file__).resolve().parents[1]


def xla_conv(x: jax.Array, k: jax.Array, stride: int, pad: int) -> jax.Array:
    return jax.lax.conv_general_dilated(x, k, (stride, stride), ((pad, pad), (pad, pad)),
                                        dimension_numbers=("NHWC", "HWIO", "NHWC"))


def test_onednn_flags_are_set_before_the_backend_starts_and_refused_after() -> None:
    code = ("import os, jax.numpy as jnp; from hrg_jax import runtime; a = runtime.enable_onednn(); "
            "flags = os.environ['XLA_FLAGS']; jnp.ones(1).block_until_ready(); "
            "os.environ['XLA_FLAGS'] = ''; b = runtime.enable_onednn(); print(a, b, flags)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}, cwd=REPO_ROOT)
    first, second, flags = out.stdout.split(maxsplit=2)
    assert (first, second) == ("True", "False")
    assert flags.split()[-2:] == list(runtime.ONEDNN_FLAGS)  # after route_convolutions' flag, if any
    assert "cannot take effect" in out.stderr


def test_onednn_is_enabled_for_a_precision_that_runs_bfloat16_only() -> None:
    """enable_onednn_for: float32 leaves XLA's flags alone, bfloat16 (asked for) sets oneDNN's, and
    auto does what choose_precision picks on this CPU."""
    code = ("import os, json; from hrg_jax import runtime; got = {}\n"
            "for p in ('float32', 'auto', 'bfloat16'):\n"
            "    os.environ.pop('XLA_FLAGS', None); on = runtime.enable_onednn_for(p)\n"
            "    got[p] = [on, os.environ.get('XLA_FLAGS', ''), runtime.choose_precision(p)[0]]\n"
            "print(json.dumps(got))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}, cwd=REPO_ROOT)
    got = json.loads(out.stdout)
    assert got["float32"] == [False, "", "float32"]
    assert got["bfloat16"][0] is True and got["bfloat16"][1].split() == list(runtime.ONEDNN_FLAGS)
    on, flags, chosen = got["auto"]
    assert on == (chosen == "bfloat16") and (flags.split() == list(runtime.ONEDNN_FLAGS)) == on


@pytest.mark.parametrize("form,kernel,stride,pad,cin", [("shift", 3, 1, 1, 16), ("im2col", 3, 2, 1, 16),
                                                         ("dot", 1, 1, 0, 16), ("im2col", 5, 2, 2, 3),
                                                         ("shift", 3, 1, 1, 4), ("im2col", 9, 3, 3, 1)])
def test_dot_forms_equal_xla_convolution_and_its_gradient(form: str, kernel: int, stride: int, pad: int,
                                                          cin: int) -> None:
    """Each lowering (shift, im2col, 1x1 dot) in float32 against XLA's convolution, values and
    both gradients (the shifted form has a hand-written VJP)."""
    rng = np.random.default_rng(kernel * 10 + stride)
    x = jnp.asarray(rng.normal(size=(2, 13, 11, cin)), jnp.float32)
    k = jnp.asarray(rng.normal(size=(kernel, kernel, cin, 8)), jnp.float32)

    def dots(x: jax.Array, k: jax.Array) -> jax.Array:
        xp = jnp.pad(x, ((0, 0), (pad, pad), (pad, pad), (0, 0)))
        if form == "shift":
            return conv_ops.shift_conv(xp, k.transpose(2, 0, 1, 3).reshape(cin, -1), kernel, kernel)
        n, h, wd, _ = xp.shape
        ho, wo = (h - kernel) // stride + 1, (wd - kernel) // stride + 1
        patches = xp if form == "dot" else conv_ops.im2col(xp, kernel, kernel, stride)
        return jnp.dot(patches.reshape(n * ho * wo, -1), k.reshape(-1, 8)).reshape(n, ho, wo, -1)

    ref, ref_vjp = jax.vjp(lambda x, k: xla_conv(x, k, stride, pad), x, k)
    got, got_vjp = jax.vjp(dots, x, k)
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-4)
    g = jnp.asarray(rng.normal(size=ref.shape), jnp.float32)
    for a, b in zip(got_vjp(g), ref_vjp(g)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-3)


def test_conv_form_by_dtype_and_width() -> None:
    """float32 keeps XLA's convolution; bfloat16 uses dots only when both widths are large."""
    assert conv_ops.conv_form((3, 3, 64, 64), 1, jnp.float32) == "xla"
    assert conv_ops.conv_form((3, 3, 64, 64), 1, jnp.bfloat16) == "shift"
    assert conv_ops.conv_form((3, 3, 64, 64), 2, jnp.bfloat16) == "im2col"
    assert conv_ops.conv_form((1, 1, 64, 64), 1, jnp.bfloat16) == "dot"
    assert conv_ops.conv_form((3, 3, 16, 64), 1, jnp.bfloat16) == "xla32"
    assert conv_ops.conv_form((1, 1, 64, 1), 1, jnp.bfloat16) == "xla32"
    packed = conv_ops.pack_kernel(jnp.arange(3 * 3 * 64 * 32, dtype=jnp.float32).reshape(3, 3, 64, 32), 1, jnp.bfloat16)
    assert packed.shape == (64, 9 * 32) and packed.dtype == jnp.bfloat16


def test_packed_variables_give_the_same_bits() -> None:
    """prepare_inference only moves work out of the call: same outputs, bit for bit, in both dtypes."""
    x = jnp.asarray(np.random.default_rng(0).normal(size=(1, 64, 64, 1)), jnp.float32)
    for dtype in (None, jnp.bfloat16):
        m = models.get("hrgnet_tiny", input_channels=1, **({"dtype": dtype} if dtype else {}))
        v = jax.jit(lambda k, m=m: m.init(k, x, train=False))(jax.random.key(1))
        assert "packed" not in v
        packed = models.prepare_inference(m, v, 64)
        assert set(packed) == set(v) | {"packed"}
        run = jax.jit(lambda variables, m=m: m.apply(variables, x, train=False))  # one compile, not op by op
        a, b = run(v), run(packed)
        for key in a:
            assert np.array_equal(np.asarray(a[key]), np.asarray(b[key])), key
    # float32 inference skips the packing (a copy of the kernels): jitted, the same bits as packed
    m = models.get("hrgnet_tiny", input_channels=1)
    v = jax.jit(lambda k: m.init(k, x, train=False))(jax.random.key(1))
    spec = {"model": "hrgnet_tiny", "input_channels": 1, "overrides": {}}
    module, plain = models.inference_model(spec, m, v, "float32", 64)
    assert "packed" not in plain
    run = jax.jit(lambda variables: module.apply(variables, x, train=False))
    a, b = run(plain), run(models.prepare_inference(m, v, 64))
    for key in a:
        assert np.array_equal(np.asarray(a[key]), np.asarray(b[key])), key


def test_bfloat16_network_stays_close_to_float32() -> None:
    """Same weights, bfloat16 compute: the maps agree to within a few percent of each map's
    spread (RMS), including the 1-feature heads that run in float32."""
    x = jnp.asarray(np.random.default_rng(0).normal(size=(2, 64, 64, 1)), jnp.float32)
    wide = {"stem_channels": 32, "widths": (32, 48, 64, 96), "head_channels": 32}  # every conv on the dot path
    m32 = models.get("hrgnet_tiny", input_channels=1, **wide)
    m16 = models.get("hrgnet_tiny", input_channels=1, dtype=jnp.bfloat16, **wide)
    v = jax.jit(lambda k: m32.init(k, x, train=False))(jax.random.key(2))  # one compile, not op by op
    a, b = (jax.jit(lambda v, m=m: m.apply(v, x, train=False))(v) for m in (m32, m16))
    for key in a:
        assert b[key].dtype == jnp.float32
        rms = float(jnp.sqrt(jnp.mean(jnp.square(a[key] - b[key])))) / float(jnp.std(a[key]))
        assert rms < 0.05, (key, rms)


def test_bfloat16_train_step_follows_float32() -> None:
    """The gradient in bfloat16 compute points the way of float32's (cosine measured 0.92 on this
    random tiny net; a wrong sign or a dropped term in the hand-written VJP gives ~0)."""
    x = jnp.asarray(np.random.default_rng(0).normal(size=(2, 64, 64, 1)), jnp.float32)
    m32 = models.get("hrgnet_tiny", input_channels=1)
    m16 = models.get("hrgnet_tiny", input_channels=1, dtype=jnp.bfloat16)
    v = jax.jit(lambda k: m32.init(k, x, train=False))(jax.random.key(3))  # one compile, not op by op

    def grads(m: object) -> jax.Array:
        def loss(p: dict) -> jax.Array:
            out, _ = m.apply({**v, "params": p}, x, train=True, mutable=["batch_stats"])
            return sum(jnp.mean(jnp.square(out[k] - 0.5)) for k in layers.HEADS)

        leaves = jax.tree_util.tree_leaves(jax.jit(jax.grad(loss))(v["params"]))  # one compile, not op by op
        return jnp.concatenate([g.ravel() for g in leaves])

    g32, g16 = grads(m32), grads(m16)
    cos = float(jnp.dot(g32, g16) / (jnp.linalg.norm(g32) * jnp.linalg.norm(g16)))
    assert cos > 0.85, cos


def test_released_ggcnn_scores_the_same_in_bfloat16(converted_ggcnn: Path, real_cornell_dir: Path,
                                                    tmp_path: Path) -> None:
    """The released Cornell weights on the 20 real Cornell images: bfloat16 within one image of
    float32 (measured: 10 and 10 of 20), top-5 too."""
    res = {}
    for p in ("float32", "bfloat16"):
        res[p] = evaluate_main([str(converted_ggcnn), "--dataset", "cornell", "--data-dir", str(real_cornell_dir),
                                "--split", "all", "--batch-size", "10", "--precision", p, "--out", str(tmp_path / p)])
        assert res[p]["precision"] == p
    for key in ("accuracy", "accuracy_topn"):
        assert abs(res["float32"][key] - res["bfloat16"][key]) * 20 <= 1, (key, res)


def _cpu(monkeypatch, flags: str | None, env: dict[str, str] | None = None) -> None:
    from hrg_jax import machine

    monkeypatch.setattr(machine, "_cpuinfo", lambda: ("Test CPU", None if flags is None else frozenset(flags.split())))
    for k in ("XLA_FLAGS", "ONEDNN_MAX_CPU_ISA"):
        monkeypatch.delenv(k, raising=False)
    for k, v in (env or {}).items():
        monkeypatch.setenv(k, v)


def test_eigen_convolutions_follow_the_cpu_and_its_cap(monkeypatch) -> None:
    from hrg_jax.machine import eigen_convolutions_faster

    amx = "avx2 avx512f avx512_bf16 amx_bf16 amx_tile"
    _cpu(monkeypatch, amx)
    assert eigen_convolutions_faster() == (False, "AVX-512")
    _cpu(monkeypatch, "avx2 fma")
    assert eigen_convolutions_faster() == (True, "no AVX-512")
    _cpu(monkeypatch, amx, {"XLA_FLAGS": "--xla_cpu_max_isa=AVX2"})
    assert eigen_convolutions_faster() == (True, "XLA_FLAGS --xla_cpu_max_isa=AVX2")
    _cpu(monkeypatch, amx, {"XLA_FLAGS": "--xla_cpu_max_isa=AVX512F"})
    assert not eigen_convolutions_faster()[0]
    _cpu(monkeypatch, None)
    assert eigen_convolutions_faster() == (False, "CPU flags unknown")


@pytest.mark.parametrize("env, appended", [({}, None), ({"HRG_JAX_XLA_DEFAULTS": "0"}, False),
                                           ({"XLA_FLAGS": "--xla_cpu_experimental_ynn_fusion_type=LIBRARY_FUSION_TYPE_REDUCE"}, False)])
def test_configure_xla_routes_convolutions_unless_told_not_to(env: dict, appended: bool | None) -> None:
    """Importing every package of hrg-jax leaves XLA_FLAGS as it was; ``configure_xla`` (what the
    entry points call) routes the convolutions where the CPU wants it and keeps the user's flags."""
    code = ("import json, os, hrg_jax, hrg_jax.train, hrg_jax.evaluate, hrg_jax.predict, sim.sweep; "
            "import hrg_jax.machine as m, hrg_jax.runtime as r; imported = os.environ.get('XLA_FLAGS', ''); "
            "r.configure_xla(); "
            "print(json.dumps([imported, os.environ.get('XLA_FLAGS', ''), m.eigen_convolutions_faster()[0]]))")
    base = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "HRG_JAX_XLA_DEFAULTS")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env={**base, **env},
                         cwd=REPO_ROOT).stdout
    imported, flags, here = json.loads(out.splitlines()[-1])
    assert imported == env.get("XLA_FLAGS", "")  # no side effect on import
    expected = here if appended is None else appended
    assert (runtime.EIGEN_CONVOLUTIONS in flags) == expected, (flags, here)
    assert flags.startswith(env.get("XLA_FLAGS", ""))  # the user's own flags are kept


def test_precision_on_another_platform_is_float32_unless_asked(monkeypatch) -> None:
    """On a GPU the host CPU's bfloat16 flags say nothing: auto keeps float32 there."""
    monkeypatch.setattr(runtime, "jax_platform", lambda: "gpu")
    monkeypatch.setattr(runtime, "fast_bfloat16", lambda: (True, "a CPU with AMX"))
    assert runtime.choose_precision("auto")[:1] == ("float32",) and "gpu" in runtime.choose_precision("auto")[1]
    assert runtime.choose_precision("bfloat16") == ("bfloat16", "requested (JAX platform gpu)", False)
    monkeypatch.setattr(runtime, "jax_platform", lambda: "cpu")
    assert runtime.choose_precision("auto")[0] == "bfloat16"


def test_precision_auto_follows_the_cpu_and_its_caps(monkeypatch, caplog) -> None:
    from hrg_jax.runtime import resolve_precision

    amx = "avx2 avx512f avx512_bf16 amx_bf16 amx_tile"
    _cpu(monkeypatch, amx)
    assert resolve_precision("auto") == ("bfloat16", "auto: Test CPU has AMX and AVX512-BF16")
    _cpu(monkeypatch, amx, {"XLA_FLAGS": "--xla_cpu_max_isa=AVX2"})
    chosen, why = resolve_precision("auto")
    assert chosen == "float32" and "--xla_cpu_max_isa=AVX2" in why
    _cpu(monkeypatch, amx, {"ONEDNN_MAX_CPU_ISA": "AVX2"})
    assert resolve_precision("auto")[0] == "float32"
    _cpu(monkeypatch, amx, {"XLA_FLAGS": "--xla_cpu_max_isa=AMX"})
    assert resolve_precision("auto")[0] == "bfloat16"
    _cpu(monkeypatch, "avx2 fma")
    assert resolve_precision("auto")[0] == "float32"
    with caplog.at_level("WARNING", logger="hrg_jax"):
        assert resolve_precision("bfloat16")[0] == "bfloat16"
    assert "will run slower than float32" in caplog.text
    _cpu(monkeypatch, None)
    assert resolve_precision("auto") == ("float32", "auto: Test CPU: CPU flags unknown (bfloat16 would run slower "
                                                    "than float32)")
    with pytest.raises(ValueError, match="precision must be one of"):
        resolve_precision("float16")
