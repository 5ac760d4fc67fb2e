"""PyTorch reference models with the state_dict layouts of the original code (HRNet's official
HRG-Net, dougsm's GG-CNN, skumra's GR-ConvNet, the authors' U-Net) and our FCN, built from the
same config dataclasses as the JAX models. Used by the conversion tests and the benchmark."""
from __future__ import annotations

import torch
import torch.nn as tnn
import torch.nn.functional as F

from hrg_jax.models import get
from hrg_jax.models.fcn import FCNConfig
from hrg_jax.models.ggcnn import GGCNNConfig
from hrg_jax.models.grconvnet import GRConvNetConfig
from hrg_jax.models.hrgnet import HRNetConfig
from hrg_jax.models.unet import UNetConfig


def bn(c: int) -> tnn.BatchNorm2d:
    return tnn.BatchNorm2d(c, momentum=0.1)


def up(x: torch.Tensor, size) -> torch.Tensor:
    return F.interpolate(x, size=size, mode="bilinear", align_corners=False)


def outputs(m: tnn.Module, x: torch.Tensor, size) -> dict[str, torch.Tensor]:
    return {k: getattr(m, f"{k}_output")(x)[:, 0, : size[0], : size[1]] for k in ("pos", "cos", "sin", "width")}


class Basic(tnn.Module):
    def __init__(self, c: int) -> None:
        super().__init__()
        self.conv1, self.bn1 = tnn.Conv2d(c, c, 3, 1, 1, bias=False), bn(c)
        self.conv2, self.bn2 = tnn.Conv2d(c, c, 3, 1, 1, bias=False), bn(c)

    def forward(self, x):
        return F.relu(self.bn2(self.conv2(F.relu(self.bn1(self.conv1(x))))) + x)


class Bottleneck(tnn.Module):
    def __init__(self, cin: int, planes: int) -> None:
        super().__init__()
        self.conv1, self.bn1 = tnn.Conv2d(cin, planes, 1, bias=False), bn(planes)
        self.conv2, self.bn2 = tnn.Conv2d(planes, planes, 3, 1, 1, bias=False), bn(planes)
        self.conv3, self.bn3 = tnn.Conv2d(planes, 4 * planes, 1, bias=False), bn(4 * planes)
        self.downsample = (tnn.Sequential(tnn.Conv2d(cin, 4 * planes, 1, bias=False), bn(4 * planes))
                           if cin != 4 * planes else None)

    def forward(self, x):
        y = F.relu(self.bn1(self.conv1(x)))
        y = F.relu(self.bn2(self.conv2(y)))
        y = self.bn3(self.conv3(y))
        return F.relu(y + (self.downsample(x) if self.downsample is not None else x))


class HRModule(tnn.Module):
    def __init__(self, widths, blocks: int) -> None:
        super().__init__()
        n = len(widths)
        self.branches = tnn.ModuleList(tnn.Sequential(*[Basic(w) for _ in range(blocks)]) for w in widths)
        fuse = []
        for i in range(n):
            row = []
            for j in range(n):
                if j > i:
                    row.append(tnn.Sequential(tnn.Conv2d(widths[j], widths[i], 1, bias=False), bn(widths[i])))
                elif j == i:
                    row.append(None)
                else:
                    steps = []
                    for k in range(i - j):
                        last = k == i - j - 1
                        co = widths[i] if last else widths[j]
                        layers = [tnn.Conv2d(widths[j], co, 3, 2, 1, bias=False), bn(co)]
                        steps.append(tnn.Sequential(*(layers if last else layers + [tnn.ReLU()])))
                    row.append(tnn.Sequential(*steps))
            fuse.append(tnn.ModuleList(row))
        self.fuse_layers = tnn.ModuleList(fuse) if n > 1 else None

    def forward(self, xs):
        xs = [b(x) for b, x in zip(self.branches, xs)]
        if self.fuse_layers is None:
            return xs
        out = []
        for i, row in enumerate(self.fuse_layers):
            y = xs[0] if i == 0 else row[0](xs[0])
            for j in range(1, len(xs)):
                if j == i:
                    y = y + xs[j]
                elif j > i:
                    y = y + up(row[j](xs[j]), xs[i].shape[-2:])
                else:
                    y = y + row[j](xs[j])
            out.append(F.relu(y))
        return out


def transition(pre, cur) -> tnn.ModuleList:
    layers = []
    for i, c in enumerate(cur):
        if i < len(pre):
            layers.append(tnn.Sequential(tnn.Conv2d(pre[i], c, 3, 1, 1, bias=False), bn(c), tnn.ReLU())
                          if c != pre[i] else None)
        else:
            steps = []
            for j in range(i + 1 - len(pre)):
                co = c if j == i - len(pre) else pre[-1]
                steps.append(tnn.Sequential(tnn.Conv2d(pre[-1], co, 3, 2, 1, bias=False), bn(co), tnn.ReLU()))
            layers.append(tnn.Sequential(*steps))
    return tnn.ModuleList(layers)


class HRNet(tnn.Module):
    """HRG-Net with the key names of HRNet's official code (docs/FACTS.md §4)."""

    def __init__(self, cin: int, cfg: HRNetConfig) -> None:
        super().__init__()
        self.cfg, s = cfg, cfg.stem_channels
        self.conv1, self.bn1 = tnn.Conv2d(cin, s, 3, 2, 1, bias=False), bn(s)
        self.conv2, self.bn2 = tnn.Conv2d(s, s, 3, 2, 1, bias=False), bn(s)
        p = cfg.stage1_planes
        self.layer1 = tnn.Sequential(*[Bottleneck(s if b == 0 else 4 * p, p) for b in range(cfg.stage1_blocks)])
        pre = [4 * p]
        for t, (mods, blocks) in enumerate(zip(cfg.num_modules, cfg.num_blocks)):
            cur = list(cfg.widths[: t + 2])
            setattr(self, f"transition{t + 1}", transition(pre, cur))
            setattr(self, f"stage{t + 2}", tnn.Sequential(*[HRModule(cur, blocks) for _ in range(mods)]))
            pre = cur
        c = sum(pre) if cfg.layer_fusion else pre[0]
        self.last_layer = tnn.Sequential(tnn.Conv2d(c, c, 1), bn(c), tnn.ReLU(), tnn.Conv2d(c, cfg.head_channels, 1))
        for k in ("pos", "cos", "sin", "width"):
            setattr(self, f"{k}_output", tnn.Conv2d(cfg.head_channels, 1, 1))

    def forward(self, x):
        size = x.shape[-2:]
        x = F.relu(self.bn1(self.conv1(x)))
        x = F.relu(self.bn2(self.conv2(x)))
        xs = [self.layer1(x)]
        for t in range(len(self.cfg.num_modules)):
            trans = getattr(self, f"transition{t + 1}")
            xs = [xs[min(i, len(xs) - 1)] if m is None else m(xs[min(i, len(xs) - 1)]) for i, m in enumerate(trans)]
            xs = getattr(self, f"stage{t + 2}")(xs)
        if self.cfg.layer_fusion:
            x = torch.cat([xs[0]] + [up(y, xs[0].shape[-2:]) for y in xs[1:]], 1)
        else:
            x = xs[0]
        return outputs(self, up(self.last_layer(x), size), size)


class GGCNN(tnn.Module):
    """dougsm/ggcnn's GG-CNN."""

    def __init__(self, cin: int, cfg: GGCNNConfig) -> None:
        super().__init__()
        f = cfg.filters
        self.conv1 = tnn.Conv2d(cin, f[0], 9, 3, 3)
        self.conv2 = tnn.Conv2d(f[0], f[1], 5, 2, 2)
        self.conv3 = tnn.Conv2d(f[1], f[2], 3, 2, 1)
        self.convt1 = tnn.ConvTranspose2d(f[2], f[3], 3, 2, 1, output_padding=1)
        self.convt2 = tnn.ConvTranspose2d(f[3], f[4], 5, 2, 2, output_padding=1)
        self.convt3 = tnn.ConvTranspose2d(f[4], f[5], 9, 3, 3, output_padding=1)
        for k in ("pos", "cos", "sin", "width"):
            setattr(self, f"{k}_output", tnn.Conv2d(f[5], 1, 2))

    def forward(self, x):
        size = x.shape[-2:]
        for m in (self.conv1, self.conv2, self.conv3, self.convt1, self.convt2, self.convt3):
            x = F.relu(m(x))
        return outputs(self, x, size)


class Residual(tnn.Module):
    def __init__(self, c: int, bias: bool, residual: bool = True) -> None:
        super().__init__()
        self.residual = residual
        self.conv1, self.bn1 = tnn.Conv2d(c, c, 3, 1, 1, bias=bias), bn(c)
        self.conv2, self.bn2 = tnn.Conv2d(c, c, 3, 1, 1, bias=bias), bn(c)

    def forward(self, x):
        y = self.bn2(self.conv2(F.relu(self.bn1(self.conv1(x)))))
        return y + x if self.residual else F.relu(y)


class GRConvNet(tnn.Module):
    """skumra/robotic-grasping's GenerativeResnet."""

    def __init__(self, cin: int, cfg: GRConvNetConfig) -> None:
        super().__init__()
        c = cfg.channel_size
        self.conv1, self.bn1 = tnn.Conv2d(cin, c, 9, 1, 4), bn(c)
        self.conv2, self.bn2 = tnn.Conv2d(c, 2 * c, 4, 2, 1), bn(2 * c)
        self.conv3, self.bn3 = tnn.Conv2d(2 * c, 4 * c, 4, 2, 1), bn(4 * c)
        for r in range(cfg.num_res_blocks):
            setattr(self, f"res{r + 1}", Residual(4 * c, bias=True))
        self.n = cfg.num_res_blocks
        self.conv4, self.bn4 = tnn.ConvTranspose2d(4 * c, 2 * c, 4, 2, 1, output_padding=1), bn(2 * c)
        self.conv5, self.bn5 = tnn.ConvTranspose2d(2 * c, c, 4, 2, 2, output_padding=1), bn(c)
        self.conv6 = tnn.ConvTranspose2d(c, c, 9, 1, 4)
        for k in ("pos", "cos", "sin", "width"):
            setattr(self, f"{k}_output", tnn.Conv2d(c, 1, 2))

    def forward(self, x):
        size = x.shape[-2:]
        x = F.relu(self.bn1(self.conv1(x)))
        x = F.relu(self.bn2(self.conv2(x)))
        x = F.relu(self.bn3(self.conv3(x)))
        for r in range(self.n):
            x = getattr(self, f"res{r + 1}")(x)
        x = F.relu(self.bn4(self.conv4(x)))
        x = F.relu(self.bn5(self.conv5(x)))
        return outputs(self, self.conv6(x), size)


class FCN(tnn.Module):
    """The FCN / FCN-residual baselines of hrg_jax.models.fcn."""

    def __init__(self, cin: int, cfg: FCNConfig) -> None:
        super().__init__()
        c0, c1, c2 = cfg.channels
        self.conv1, self.bn1 = tnn.Conv2d(cin, c0, 9, 1, 4, bias=False), bn(c0)
        self.conv2, self.bn2 = tnn.Conv2d(c0, c1, 4, 2, 1, bias=False), bn(c1)
        self.conv3, self.bn3 = tnn.Conv2d(c1, c2, 4, 2, 1, bias=False), bn(c2)
        for r in range(cfg.num_blocks):
            setattr(self, f"block{r + 1}", Residual(c2, bias=False, residual=cfg.residual))
        self.n = cfg.num_blocks
        self.up1, self.bn4 = tnn.ConvTranspose2d(c2, c1, 4, 2, 1, bias=False), bn(c1)
        self.up2, self.bn5 = tnn.ConvTranspose2d(c1, c0, 4, 2, 1, bias=False), bn(c0)
        self.conv6 = tnn.Conv2d(c0, c0, 9, 1, 4)
        for k in ("pos", "cos", "sin", "width"):
            setattr(self, f"{k}_output", tnn.Conv2d(c0, 1, 1))

    def forward(self, x):
        size = x.shape[-2:]
        x = F.relu(self.bn1(self.conv1(x)))
        x = F.relu(self.bn2(self.conv2(x)))
        x = F.relu(self.bn3(self.conv3(x)))
        for r in range(self.n):
            x = getattr(self, f"block{r + 1}")(x)
        x = F.relu(self.bn4(self.up1(x)))
        x = F.relu(self.bn5(self.up2(x)))
        return outputs(self, self.conv6(x), size)


class DoubleConv(tnn.Module):
    def __init__(self, cin: int, cout: int) -> None:
        super().__init__()
        self.conv = tnn.Sequential(tnn.Conv2d(cin, cout, 3, 1, 1, bias=False), bn(cout), tnn.ReLU(),
                                   tnn.Conv2d(cout, cout, 3, 1, 1, bias=False), bn(cout), tnn.ReLU())

    def forward(self, x):
        return self.conv(x)


class UNet(tnn.Module):
    """The authors' U-Net layout."""

    def __init__(self, cin: int, cfg: UNetConfig) -> None:
        super().__init__()
        feats = cfg.features
        self.downs, self.ups = tnn.ModuleList(), tnn.ModuleList()
        for f in feats:
            self.downs.append(DoubleConv(cin, f))
            cin = f
        for f in reversed(feats):
            self.ups.append(tnn.ConvTranspose2d(2 * f, f, 2, 2))
            self.ups.append(DoubleConv(2 * f, f))
        self.bottleneck = DoubleConv(feats[-1], 2 * feats[-1])
        for k in ("pos", "cos", "sin", "width"):
            setattr(self, f"{k}_output", tnn.Conv2d(feats[0], 1, 1))

    def forward(self, x):
        size, skips = x.shape[-2:], []
        for d in self.downs:
            x = d(x)
            skips.append(x)
            x = F.max_pool2d(x, 2, 2)
        x = self.bottleneck(x)
        for k in range(0, len(self.ups), 2):
            x = self.ups[k](x)
            s = skips[-1 - k // 2]
            dh, dw = s.shape[2] - x.shape[2], s.shape[3] - x.shape[3]
            x = F.pad(x, [dw // 2, dw - dw // 2, dh // 2, dh - dh // 2])
            x = self.ups[k + 1](torch.cat([s, x], 1))
        return outputs(self, x, size)


FAMILIES = {"HRGNet": HRNet, "GGCNN": GGCNN, "GRConvNet": GRConvNet, "FCN": FCN, "UNet": UNet}


def torch_model(name: str, input_channels: int, **overrides) -> tnn.Module:
    """The PyTorch twin of registered model `name` (same config, same state_dict key names)."""
    jax_module = get(name, input_channels=input_channels, **overrides)
    return FAMILIES[type(jax_module).__name__](input_channels, jax_module.config)


def randomise_bn(net: tnn.Module, seed: int = 0) -> tnn.Module:
    """Random BatchNorm affine parameters and running statistics (so conversion bugs show)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, tnn.BatchNorm2d):
                c = m.num_features
                m.weight.copy_(1 + 0.2 * torch.randn(c, generator=g))
                m.bias.copy_(0.2 * torch.randn(c, generator=g))
                m.running_mean.copy_(0.2 * torch.randn(c, generator=g))
                m.running_var.copy_(0.5 + torch.rand(c, generator=g))
    return net
