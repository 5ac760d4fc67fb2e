"""PyTorch weight import: real GG-CNN weights, HRG-Net layouts (state_dict, DataParallel,
whole pickled module, legacy format), and refusal of malicious or malformed files."""
from __future__ import annotations

import io
import pickle
import sys
import types
import zipfile
from pathlib import Path

import numpy as np
import pytest

from hrg_jax import convert, models, torch_pickle

torch = pytest.importorskip("torch")
from torch_ref import GGCNN, HRNet, HRModule, Basic, Bottleneck, randomise_bn, torch_model  # noqa: E402

# A small HRG-Net with every structural case: 2 stage-1 blocks, several modules, 2-step fuses.
SMALL = {"stem_channels": 16, "stage1_planes": 8, "stage1_blocks": 2, "widths": (8, 16, 24, 32),
         "num_modules": (1, 2, 1), "num_blocks": (2, 1, 1), "head_channels": 5}


def torch_outputs(net: "torch.nn.Module", x: np.ndarray) -> dict[str, np.ndarray]:
    with torch.no_grad():
        out = net.eval()(torch.from_numpy(x).permute(0, 3, 1, 2))
    return {k: v.numpy() for k, v in out.items()}


def assert_close(out: dict, ref: dict) -> None:
    """Within 1e-4 of the outputs' scale (the issue's bar)."""
    for k, r in ref.items():
        assert out[k].shape == r.shape, k
        scale = max(float(np.abs(r).max()), 1e-3)
        assert float(np.abs(np.asarray(out[k]) - r).max()) <= 1e-4 * scale, k


def test_real_ggcnn_weights_convert_and_match_torch(ggcnn_cornell_weights: Path, tmp_path: Path) -> None:
    sd = convert.read_state_dict(ggcnn_cornell_weights)  # a legacy (pre-zip) torch.save file
    ref_sd = torch.load(ggcnn_cornell_weights, map_location="cpu")
    assert sd.keys() == ref_sd.keys()
    for k in sd:
        np.testing.assert_array_equal(sd[k], ref_sd[k].numpy())
    convert.main([str(ggcnn_cornell_weights), "--model", "ggcnn", "--input", "d", "--out", str(tmp_path / "gg")])
    pred = models.load(tmp_path / "gg")
    net = GGCNN(1, pred.module.config)
    net.load_state_dict(ref_sd)
    rng = np.random.default_rng(0)
    x = np.clip(rng.normal(0, 0.3, size=(2, 300, 300, 1)), -1, 1).astype(np.float32)  # depth-like
    assert_close(pred(x), torch_outputs(net, x))


@pytest.mark.parametrize("fusion", [True, False])
def test_hrgnet_state_dict_with_dataparallel_prefix(fusion: bool, tmp_path: Path) -> None:
    torch.manual_seed(1)
    net = randomise_bn(torch_model("hrgnet_tiny", 4, **SMALL, layer_fusion=fusion), seed=1)
    torch.save(torch.nn.DataParallel(net).state_dict(), tmp_path / "w.pt")  # keys 'module.conv1.weight', ...
    out = convert.convert(tmp_path / "w.pt", "hrgnet_tiny", "rgbd", tmp_path / "exp", SMALL)
    pred = models.load(out)
    assert pred.spec["overrides"]["layer_fusion"] is fusion  # inferred from last_layer.0's shape
    x = np.random.default_rng(1).normal(size=(2, 40, 48, 4)).astype(np.float32)
    assert_close(pred(x), torch_outputs(net, x))


def _save_as_authors_module(net: "torch.nn.Module", path: Path, legacy: bool) -> None:
    """torch.save(net) with the classes living in a module that no longer exists afterwards."""
    fake = types.ModuleType("authors_hrg_net_code")
    classes = (HRNet, HRModule, Basic, Bottleneck)
    saved = [c.__module__ for c in classes]
    try:
        for c in classes:
            c.__module__ = fake.__name__
            setattr(fake, c.__name__, c)
        sys.modules[fake.__name__] = fake
        torch.save(net, path, _use_new_zipfile_serialization=not legacy)
    finally:
        for c, m in zip(classes, saved):
            c.__module__ = m
        del sys.modules[fake.__name__]


@pytest.mark.filterwarnings("ignore:Couldn't retrieve source code")
@pytest.mark.parametrize("legacy", [False, True])
def test_whole_pickled_module_without_its_code(legacy: bool, tmp_path: Path) -> None:
    torch.manual_seed(2)
    net = randomise_bn(torch_model("hrgnet_tiny", 1, **SMALL), seed=2)
    _save_as_authors_module(net, tmp_path / "net.pt", legacy)
    with pytest.raises(ModuleNotFoundError):  # torch itself needs the authors' code
        torch.load(tmp_path / "net.pt", weights_only=False)
    sd = convert.read_state_dict(tmp_path / "net.pt")
    assert sd.keys() == net.state_dict().keys()
    pred = models.load(convert.convert(tmp_path / "net.pt", "hrgnet_tiny", "d", tmp_path / "exp", SMALL))
    x = np.random.default_rng(2).normal(size=(1, 32, 32, 1)).astype(np.float32)
    assert_close(pred(x), torch_outputs(net, x))


class _Evil:
    def __init__(self, func: object, arg: str) -> None:
        self.func, self.arg = func, arg

    def __reduce__(self) -> tuple:
        return self.func, (self.arg,)


def _malicious_zip(path: Path, payload: object) -> None:
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("archive/data.pkl", pickle.dumps({"conv1.weight": payload}, protocol=2))
        zf.writestr("archive/version", "3\n")


@pytest.mark.parametrize("legacy", [False, True])
@pytest.mark.parametrize("kind", ["os.system", "builtins.exec", "subprocess"])
def test_malicious_pickle_is_refused_without_running(kind: str, legacy: bool, tmp_path: Path) -> None:
    import os
    import subprocess

    marker = tmp_path / "pwned"
    payload = {"os.system": _Evil(os.system, f"touch {marker}"),
               "builtins.exec": _Evil(exec, f"open({str(marker)!r}, 'w').close()"),
               "subprocess": _Evil(subprocess.getoutput, f"touch {marker}")}[kind]
    path = tmp_path / "evil.pt"
    if legacy:
        path.write_bytes(pickle.dumps(0x1950A86A20F9469CFC6C, protocol=2) + pickle.dumps(payload, protocol=2))
    else:
        _malicious_zip(path, payload)
    with pytest.raises(torch_pickle.UnsafePickleError, match=r"refusing to load .*evil\.pt: pickle references"):
        convert.read_state_dict(path)
    assert not marker.exists()
    pickle.loads(pickle.dumps(payload, protocol=2))  # the payload is real: plain pickle runs it
    assert marker.exists()


def test_tensor_reading_past_its_storage_is_refused(tmp_path: Path) -> None:
    buf = io.BytesIO()
    torch.save({"w": torch.zeros(4)}, buf)
    data = buf.getvalue()
    # Same file, but the tensor claims 4096 elements of a 4-element storage.
    with zipfile.ZipFile(io.BytesIO(data)) as zin, zipfile.ZipFile(tmp_path / "bad.pt", "w") as zout:
        for item in zin.infolist():
            raw = zin.read(item.filename)
            if item.filename.endswith("data.pkl"):
                assert b"K\x04\x85" in raw  # the size tuple (4,): BININT1 4, TUPLE1
                raw = raw.replace(b"K\x04\x85", b"M\x00\x10\x85", 1)  # BININT2 4096
            zout.writestr(item, raw)
    with pytest.raises(pickle.UnpicklingError, match="past its storage"):
        torch_pickle.load(tmp_path / "bad.pt")


def test_key_and_shape_mismatches_are_reported() -> None:
    m = models.get("ggcnn", 1)
    sd = {k: v.numpy() for k, v in GGCNN(1, m.config).state_dict().items()}
    bad = dict(sd)
    bad.pop("conv1.bias")
    bad["extra.weight"] = np.zeros(3, np.float32)
    with pytest.raises(ValueError, match=r"missing keys \['conv1.bias'\].*unexpected keys \['extra.weight'\]"):
        convert.to_variables(bad, m, 1)
    bad = dict(sd, **{"convt2.weight": np.zeros((8, 16, 3, 3), np.float32)})
    with pytest.raises(ValueError, match=r"shape mismatch for convt2.weight: PyTorch \(8, 16, 3, 3\)"):
        convert.to_variables(bad, m, 1)
    with pytest.raises(ValueError, match="missing keys"):  # a depth model's weights for RGB-D
        convert.to_variables(sd, models.get("hrgnet_tiny", 4), 4)
