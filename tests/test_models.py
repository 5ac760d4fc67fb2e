"""Models: registry, parameter counts, a smoke run of every model, and PyTorch numerics
(BatchNorm, bilinear resize, transposed convolution, HRG-Net in training mode)."""
from __future__ import annotations

import json

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hrg_jax import models
from hrg_jax.models import conv_ops, resize, layers

try:  # the reference tests need torch (bash scripts/test.sh installs it); the rest of this file does not
    import torch
except ImportError:  # pragma: no cover - CI installs torch
    torch = None
needs_torch = pytest.mark.skipif(torch is None, reason="torch not installed: bash scripts/test.sh installs the reference")


def nchw(x: np.ndarray) -> "torch.Tensor":
    return torch.from_numpy(np.ascontiguousarray(x)).permute(0, 3, 1, 2)


def nhwc(t: "torch.Tensor") -> np.ndarray:
    return t.detach().permute(0, 2, 3, 1).numpy()


# --- registry and counts ------------------------------------------------------------------

@pytest.mark.parametrize("channels, overrides, expected", [
    (4, {}, 65_860_035), (1, {}, 65_858_307), (4, {"layer_fusion": False}, 65_329_155)])
def test_hrgnet_w48_param_counts_match_the_paper(channels: int, overrides: dict, expected: int) -> None:
    assert models.param_count("hrgnet_w48", input_channels=channels, **overrides) == expected


def test_small_hrnet_counts_are_hrnets() -> None:
    assert 1.4e6 < models.param_count("hrgnet_w18_small", 4) < 1.7e6
    assert 3.7e6 < models.param_count("hrgnet_w18_small_v2", 4) < 4.1e6
    assert models.param_count("hrgnet_tiny", 4) < 300_000
    assert 1.8e6 < models.param_count("grconvnet", 4) < 2.0e6  # docs/FACTS.md §5: ~1.9M


def test_registry_errors_are_clear() -> None:
    with pytest.raises(KeyError, match="registered models: .*hrgnet_w48"):
        models.get("hrgnet_w99")
    with pytest.raises(ValueError, match="unknown override.*'layer_fusion'"):
        models.get("hrgnet_tiny", 4, layer_fusoin=False)
    with pytest.raises(ValueError, match="input_channels"):
        models.get("ggcnn", input_channels=2)
    m = models.get("ggcnn", 1)
    with pytest.raises(ValueError, match="1 channels"):
        m.init(jax.random.key(0), jnp.zeros((1, 24, 24, 4)))


def test_overrides_reach_the_config() -> None:
    fused = models.get("hrgnet_tiny", 4)
    plain = models.get("hrgnet_tiny", 4, layer_fusion=False, widths=[8, 16, 24, 32])
    assert plain.config.widths == (8, 16, 24, 32)
    shapes = lambda m: models.registry.abstract_variables(m, 4)["params"]["last_layer.0"]["kernel"].shape  # noqa: E731
    assert shapes(fused)[2] == sum(fused.config.widths) and shapes(plain)[2] == 8


# --- every registered model runs under jit ----------------------------------------------------

@pytest.mark.parametrize("name", [n for n in models.names() if n != "ensemble"])  # members: test_ensemble
def test_every_model_builds_and_runs_under_jit(name: str) -> None:
    m = models.get(name, input_channels=3)
    x = jnp.asarray(np.random.default_rng(0).normal(size=(2, 32, 32, 3)), jnp.float32)

    def run(key: jax.Array, x: jax.Array) -> tuple[dict, dict]:
        v = m.init(key, x, train=False)
        ev = m.apply(v, x, train=False)
        tr, _ = m.apply(v, x, train=True, mutable=["batch_stats"])
        return ev, tr

    if name == "hrgnet_w48":  # 65.9M parameters: trace shapes only (its code is w18's, which runs)
        outs = jax.eval_shape(run, jax.random.key(0), x)
    else:
        outs = jax.jit(run)(jax.random.key(0), x)
    for out in outs:
        assert sorted(out) == ["cos", "pos", "sin", "width"]
        for v in out.values():
            assert v.shape == (2, 32, 32) and v.dtype == jnp.float32
            if name != "hrgnet_w48":
                assert bool(jnp.all(jnp.isfinite(v)))


_SMALL = [("hrgnet_tiny", {}), ("ggcnn", {}), ("grconvnet", {"channel_size": 4, "num_res_blocks": 1}),
          ("fcn", {"channels": (4, 8, 8), "num_blocks": 1}), ("unet", {"features": (4, 8)})]


@pytest.mark.parametrize("name, overrides", _SMALL)
def test_zero_heads_start_every_model_at_the_all_zero_maps(name: str, overrides: dict) -> None:
    """head_init "zero" (TrainConfig): the four head kernels, and nothing else, start at zero, so
    the first prediction is zero everywhere; the body keeps its random start."""
    from hrg_jax.train import init_state

    m = models.get(name, 3, **overrides)
    x = jnp.asarray(np.random.default_rng(1).normal(size=(2, 24, 24, 3)), jnp.float32)
    tx = __import__("optax").sgd(0.1)
    # jitted: one compile each, not op by op (train.py jits it too)
    torch_init = jax.jit(lambda k: init_state(m, tx, k, 3, 24))(jax.random.key(0))
    zero = jax.jit(lambda k: init_state(m, tx, k, 3, 24, "zero"))(jax.random.key(0))
    apply = jax.jit(lambda v: m.apply(v, x, train=False))
    changed = [jax.tree_util.keystr(p) for (p, a), b in zip(jax.tree_util.tree_leaves_with_path(torch_init.params),
                                                           jax.tree_util.tree_leaves(zero.params)) if not np.array_equal(a, b)]
    assert sorted(changed) == sorted(f"['{k}_output']['kernel']" for k in layers.HEADS) or name == "hrgnet_tiny"
    assert len(changed) == 4 and all(c.endswith("_output']['kernel']") for c in changed)
    out = apply({"params": zero.params, "batch_stats": zero.batch_stats})
    assert all(float(jnp.abs(v).max()) == 0.0 for v in out.values())
    assert any(float(jnp.abs(v).max()) > 0 for v in apply({"params": torch_init.params, "batch_stats":
                                                            torch_init.batch_stats}).values())
    with pytest.raises(ValueError, match="zero_heads"):
        models.zero_heads({"conv": {"kernel": jnp.ones(3)}})


def test_multiply_adds_follow_the_convolutions() -> None:
    """Half XLA's operation count: within a few percent of a hand count of the convolutions' taps
    (XLA leaves out the taps on the zero padding and adds the elementwise ops), and about 4x for
    twice the input side."""
    fcn = dict(channels=(4, 8, 8), num_blocks=1)
    small, large = models.multiply_adds("fcn", 3, 32, **fcn), models.multiply_adds("fcn", 3, 64, **fcn)
    assert 3.9 < large / small < 4.5  # the 9x9 convs' padded border is a larger share at 32 px
    got = models.multiply_adds("unet", 1, 32, features=(4,))
    # downs.0 (1->4->4) and ups.1 (8->4->4) at 32x32, the bottleneck (4->8->8) at 16x16, 3x3 taps;
    # the 2x2 transposed conv (8->4) and the four 1x1 heads
    taps = 32 * 32 * 9 * (1 * 4 + 4 * 4) + 16 * 16 * 9 * (4 * 8 + 8 * 8) + 32 * 32 * 9 * (8 * 4 + 4 * 4)
    taps += 32 * 32 * 8 * 4 + 32 * 32 * 4 * 4
    assert 0.85 * taps < got < 1.1 * taps, (got, taps)


@pytest.mark.parametrize("name, overrides", _SMALL)
def test_outputs_at_input_resolution_for_odd_sizes(name: str, overrides: dict) -> None:
    m = models.get(name, 1, **overrides)
    x = jax.ShapeDtypeStruct((1, 37, 46, 1), jnp.float32)
    out = jax.eval_shape(lambda x: m.apply(m.init(jax.random.key(0), x), x), x)
    assert {k: v.shape for k, v in out.items()} == {k: (1, 37, 46) for k in layers.HEADS}


# --- PyTorch numerics ---------------------------------------------------------------------------

@needs_torch
def test_batchnorm_matches_torch_in_training_and_evaluation() -> None:
    rng = np.random.default_rng(1)
    xs = [rng.normal(2.0, 3.0, size=(3, 5, 4, 6)).astype(np.float32) for _ in range(2)]
    bn_t = torch.nn.BatchNorm2d(6, momentum=0.1, eps=1e-5)
    with torch.no_grad():
        bn_t.weight.copy_(torch.linspace(0.5, 1.5, 6))
        bn_t.bias.copy_(torch.linspace(-1, 1, 6))
    bn = layers.BatchNorm()
    v = bn.init(jax.random.key(0), xs[0], train=False)
    v = {"params": {"scale": jnp.linspace(0.5, 1.5, 6), "bias": jnp.linspace(-1, 1, 6)},
         "batch_stats": v["batch_stats"]}
    bn_t.train()
    for x in xs:  # two steps: running stats use PyTorch's unbiased variance
        y, upd = bn.apply(v, x, train=True, mutable=["batch_stats"])
        v = {**v, **upd}
        np.testing.assert_allclose(np.asarray(y), nhwc(bn_t(nchw(x))), atol=1e-5)
    np.testing.assert_allclose(np.asarray(v["batch_stats"]["mean"]), bn_t.running_mean.numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(v["batch_stats"]["var"]), bn_t.running_var.numpy(), rtol=1e-5)
    bn_t.eval()
    np.testing.assert_allclose(np.asarray(bn.apply(v, xs[0], train=False)), nhwc(bn_t(nchw(xs[0]))), atol=1e-5)


@needs_torch
@pytest.mark.parametrize("src, dst", [((7, 7), (56, 56)), ((5, 3), (13, 11)), ((2, 2), (4, 4)),
                                      ((16, 16), (5, 5)), ((13, 9), (7, 4)), ((12, 12), (6, 6)),
                                      ((7, 5), (14, 20)), ((3, 3), (24, 3)), ((1, 4), (4, 8))])
def test_bilinear_resize_matches_torch_align_corners_false(src: tuple, dst: tuple) -> None:
    x = np.random.default_rng(2).normal(size=(2, *src, 3)).astype(np.float32)
    ref = nhwc(torch.nn.functional.interpolate(nchw(x), size=dst, mode="bilinear", align_corners=False))
    np.testing.assert_allclose(np.asarray(resize.resize_bilinear(jnp.asarray(x), dst)), ref, atol=1e-5)


@needs_torch
@pytest.mark.parametrize("k, s, p, op, n", [(3, 2, 1, 1, 5), (5, 2, 2, 1, 6), (9, 3, 3, 1, 4), (4, 2, 1, 0, 5),
                                            (4, 2, 2, 1, 7), (2, 2, 0, 0, 3), (9, 1, 4, 0, 6), (3, 1, 0, 0, 4)])
def test_conv_transpose_matches_torch(k: int, s: int, p: int, op: int, n: int) -> None:
    rng = np.random.default_rng(3)
    x = rng.normal(size=(2, n, n + 1, 3)).astype(np.float32)
    t = torch.nn.ConvTranspose2d(3, 5, k, s, p, output_padding=op)
    layer = layers.ConvTranspose(5, k, s, p, op)
    v = {"params": {"kernel": jnp.asarray(t.weight.detach().numpy().transpose(2, 3, 1, 0)),
                    "bias": jnp.asarray(t.bias.detach().numpy())}}
    assert jax.tree_util.tree_map(jnp.shape, layer.init(jax.random.key(0), x)) == jax.tree_util.tree_map(jnp.shape, v)
    ref = nhwc(t(nchw(x)))
    np.testing.assert_allclose(np.asarray(layer.apply(v, x)), ref, atol=1e-5)


@needs_torch
@pytest.mark.parametrize("k, s, n", [(3, 2, 8), (3, 2, 7), (9, 3, 20), (4, 2, 9), (5, 2, 10)])
def test_strided_conv_padding_matches_torch(k: int, s: int, n: int) -> None:
    x = np.random.default_rng(4).normal(size=(1, n, n, 2)).astype(np.float32)
    p = (k - 1) // 2 if k != 4 else 1
    t = torch.nn.Conv2d(2, 3, k, s, p)
    layer = layers.conv(3, k, s, p, name="c")
    v = {"params": {"kernel": jnp.asarray(t.weight.detach().numpy().transpose(2, 3, 1, 0)),
                    "bias": jnp.asarray(t.bias.detach().numpy())}}
    np.testing.assert_allclose(np.asarray(layer.apply(v, x)), nhwc(t(nchw(x))), atol=1e-5)


@needs_torch
def test_hrgnet_training_step_matches_torch() -> None:
    """Train-mode forward (batch statistics) and the running-statistics update of a whole HRG-Net."""
    from torch_ref import randomise_bn, torch_model
    from hrg_jax.convert import to_variables

    torch.manual_seed(0)
    net = randomise_bn(torch_model("hrgnet_tiny", 4)).train()
    m = models.get("hrgnet_tiny", 4)
    # Copies: t.numpy() shares memory with the torch buffers that the train-mode forward below
    # updates in place, and JAX may read its inputs asynchronously (zero-copy on CPU).
    v = to_variables({k: t.numpy().copy() for k, t in net.state_dict().items()}, m, 4)
    x = np.random.default_rng(5).normal(size=(2, 32, 32, 4)).astype(np.float32)
    out, upd = jax.block_until_ready(jax.jit(lambda v, x: m.apply(v, x, train=True, mutable=["batch_stats"]))(v, x))
    ref = net(nchw(x))
    for k in layers.HEADS:
        np.testing.assert_allclose(np.asarray(out[k]), ref[k].detach().numpy(), atol=1e-4)
    after = to_variables({k: t.numpy() for k, t in net.state_dict().items()}, m, 4)["batch_stats"]
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5), upd["batch_stats"], after)


# --- faster forms of the same maps (docs/PERFORMANCE.md) ----------------------------------------

@pytest.mark.parametrize("k, s, p, cin, cout", [
    (3, 1, 1, 8, 2), (3, 2, 1, 16, 2), (1, 1, 0, 6, 3), (3, 1, 1, 4, 4),  # shifted output gradient
    (9, 3, 4, 2, 3), (5, 2, 2, 3, 2), (4, 2, 1, 2, 3), (1, 2, 0, 3, 4), (2, 1, 0, 2, 5),  # im2col
    (3, 1, 1, 6, 6), (3, 2, 1, 5, 7), (2, 1, 0, 5, 8)])  # XLA's own with Eigen's convolutions
@pytest.mark.parametrize("eigen", [False, True])
def test_conv_kernel_gradient_as_a_product_equals_autodiff(k: int, s: int, p: int, cin: int, cout: int,
                                                           eigen: bool) -> None:
    # With Eigen's convolutions k x k convs wider than 4 channels keep XLA's own kernel gradient.
    rng = np.random.default_rng(7)
    x = jnp.asarray(rng.normal(size=(3, 11, 12, cin)), jnp.float32)
    w = jnp.asarray(rng.normal(size=(k, k, cin, cout)), jnp.float32)
    pad = ((p, p), (p, p))
    y0, vjp0 = jax.vjp(lambda x, w: conv_ops.lax_conv(x, w, s, pad), x, w)
    g = jnp.asarray(rng.normal(size=y0.shape), jnp.float32)
    with conv_ops.kernel_gradients("xla" if eigen else "product"):
        y, vjp = jax.vjp(lambda x, w: conv_ops.xla_conv(x, w, s, pad), x, w)
        grads = vjp(g)
    np.testing.assert_array_equal(np.asarray(y), np.asarray(y0))
    for got, ref in zip(grads, vjp0(g)):
        np.testing.assert_allclose(np.asarray(got), np.asarray(ref), rtol=1e-5, atol=1e-4)


def test_kernel_gradient_form_is_the_callers_not_the_process_flags(monkeypatch: pytest.MonkeyPatch) -> None:
    """The traced gradient of a wide 3x3 conv follows kernel_gradients() alone: the same jaxpr
    whatever XLA_FLAGS say, XLA's own kernel gradient (one more convolution) only under "xla"."""
    x, w = jnp.ones((1, 8, 8, 6)), jnp.ones((3, 3, 6, 6))
    loss = lambda w: jnp.sum(conv_ops.xla_conv(x, w, 1, ((1, 1), (1, 1))) ** 2)

    def traced(form: str) -> str:
        with conv_ops.kernel_gradients(form):
            return str(jax.make_jaxpr(jax.grad(loss))(w))

    texts = {}
    for flags in ("", "--xla_cpu_experimental_ynn_fusion_type=-LIBRARY_FUSION_TYPE_INDIVIDUAL_CONVOLUTION"):
        monkeypatch.setenv("XLA_FLAGS", flags)
        texts[flags] = (traced("product"), traced("xla"), str(jax.make_jaxpr(jax.grad(loss))(w)))
    (a, b, default), again = texts.values()
    assert again == (a, b, default) and default == a, "the flags change nothing; the default is the product"
    assert b.count("conv_general_dilated") == a.count("conv_general_dilated") + 1
    with pytest.raises(ValueError, match="choose from"):
        with conv_ops.kernel_gradients("eigen"):
            pass


@pytest.mark.parametrize("n, k, o, max_bytes", [(6, 40, 3, 64 << 20), (6, 3, 40, 64 << 20), (5, 8, 8, 600), (1, 4, 4, 64)])
def test_batched_gram_is_the_product_over_all_rows(n: int, k: int, o: int, max_bytes: int) -> None:
    rng = np.random.default_rng(8)
    a, b = rng.normal(size=(n, 13, k)).astype(np.float32), rng.normal(size=(n, 13, o)).astype(np.float32)
    got = conv_ops.batched_gram(jnp.asarray(a), jnp.asarray(b), max_bytes)
    np.testing.assert_allclose(np.asarray(got), a.reshape(-1, k).T @ b.reshape(-1, o), rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("src, dst", [((7, 5), (56, 10)), ((1, 3), (4, 9)), ((2, 6), (6, 6)), ((4, 4), (32, 32))])
def test_upsampling_gradient_equals_the_dense_resize_gradient(src: tuple, dst: tuple) -> None:
    rng = np.random.default_rng(11)
    x = jnp.asarray(rng.normal(size=(2, *src, 3)), jnp.float32)
    g = jnp.asarray(rng.normal(size=(2, *dst, 3)), jnp.float32)
    _, vjp = jax.vjp(lambda x: resize.resize_bilinear(x, dst), x)
    _, vjp_dense = jax.vjp(lambda x: jax.image.resize(x, (2, *dst, 3), "bilinear", antialias=False), x)
    np.testing.assert_allclose(np.asarray(vjp(g)[0]), np.asarray(vjp_dense(g)[0]), rtol=1e-5, atol=1e-5)


def test_upsampled_concat_conv_equals_the_conv_of_the_concatenation() -> None:
    rng = np.random.default_rng(9)
    xs = [jnp.asarray(rng.normal(size=(2, 16 // 2**i, 16 // 2**i, 3 + i)), jnp.float32) for i in range(4)]
    layer = layers.UpsampledConcatConv1x1(7)
    v = layer.init(jax.random.key(0), xs)
    assert jax.tree_util.tree_map(jnp.shape, v) == {"params": {"kernel": (1, 1, 18, 7), "bias": (7,)}}
    v = jax.tree_util.tree_map(lambda t: t + 0.1, v)  # a non-zero bias
    def reference(v: dict, xs: list) -> jax.Array:
        cat = jnp.concatenate([xs[0]] + [resize.resize_bilinear(x, (16, 16)) for x in xs[1:]], axis=-1)
        return layers.conv(7, 1, padding=0, name="c").apply(v, cat)

    np.testing.assert_allclose(np.asarray(jax.jit(layer.apply)(v, xs)), np.asarray(jax.jit(reference)(v, xs)),
                               rtol=1e-5, atol=1e-5)
    # Its written-out gradient against autodiff of the concatenation form.
    probe = jnp.asarray(rng.normal(size=(2, 16, 16, 7)), jnp.float32)
    got = jax.jit(jax.grad(lambda v, xs: jnp.sum(layer.apply(v, xs) * probe), argnums=(0, 1)))(v, xs)
    ref = jax.jit(jax.grad(lambda v, xs: jnp.sum(reference(v, xs) * probe), argnums=(0, 1)))(v, xs)
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-4), got, ref)
    # The sum is its own buffer in both passes (layers.materialize): one barrier forward, one
    # on its cotangent.
    grad_hlo = jax.jit(jax.value_and_grad(lambda v: jnp.sum(layer.apply(v, xs) * probe))).lower(v).as_text()
    assert grad_hlo.count("optimization_barrier") == 2


def test_the_four_heads_run_as_one_conv_with_the_parameters_and_init_of_four() -> None:
    class Four(nn.Module):
        @nn.compact
        def __call__(self, x: jax.Array) -> dict:
            return {k: layers.conv(1, 2, padding=0, name=f"{k}_output")(x)[..., 0] for k in layers.HEADS}

    class One(nn.Module):
        @nn.compact
        def __call__(self, x: jax.Array) -> dict:
            return layers.heads(x, 2)

    x = jnp.asarray(np.random.default_rng(10).normal(size=(2, 9, 8, 5)), jnp.float32)
    v4, v1 = Four().init(jax.random.key(3), x), One().init(jax.random.key(3), x)
    jax.tree_util.tree_map(np.testing.assert_array_equal, v1, v4)  # same tree, same initial values
    out1, out4 = One().apply(v1, x), Four().apply(v4, x)
    for k in layers.HEADS:
        np.testing.assert_allclose(np.asarray(out1[k]), np.asarray(out4[k]), rtol=1e-6, atol=1e-6)


# --- exported model format -----------------------------------------------------------------------

def test_save_and_load_roundtrip(tmp_path) -> None:
    m = models.get("hrgnet_tiny", 1, layer_fusion=False)
    x = jnp.asarray(np.random.default_rng(6).normal(size=(1, 32, 32, 1)), jnp.float32)
    v = jax.jit(m.init)(jax.random.key(1), x)
    models.save(tmp_path / "exp", "hrgnet_tiny", 1, v, input_mode="d", overrides={"layer_fusion": False})
    spec = json.loads((tmp_path / "exp" / "model.json").read_text())
    assert spec["width_scale"] == 150.0 and spec["overrides"] == {"layer_fusion": False}
    pred = models.load(tmp_path / "exp")
    assert pred.spec["input"] == "d" and pred.module == m
    ref = jax.jit(lambda v, x: m.apply(v, x, train=False))(v, x)  # the predictor is jitted too
    out = pred(np.asarray(x))
    for k in layers.HEADS:
        np.testing.assert_array_equal(np.asarray(out[k]), np.asarray(ref[k]))
    with pytest.raises(FileNotFoundError, match="model.json"):
        models.load(tmp_path)


def test_abstract_variables_are_traced_once_and_handed_out_as_copies() -> None:
    """models.abstract_variables traces a module's init once a process per (module, channels,
    size); every caller gets its own containers, so one caller's edit reaches no other."""
    traces = []

    class Counted(nn.Module):
        width: int = 3

        @nn.compact
        def __call__(self, x: jax.Array, train: bool = False) -> jax.Array:
            traces.append(x.shape)
            return nn.Dense(self.width)(x)

    a = models.abstract_variables(Counted(), 2, 8)
    a["params"]["Dense_0"]["kernel"] = "edited"
    b = models.abstract_variables(Counted(), 2, 8)
    assert b["params"]["Dense_0"]["kernel"].shape == (2, 3) and len(traces) == 1
    models.abstract_variables(Counted(width=4), 2, 8)
    models.abstract_variables(Counted(), 2, 16)
    assert len(traces) == 3  # another field or size is traced afresh
