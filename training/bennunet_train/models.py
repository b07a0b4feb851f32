"""Network architectures. Dense layers are written as MatMul + Add (not Gemm) and batch
norm is folded into the convolutions before export, so onnxruntime's static QOperator
quantization (Conv, MatMul) yields graphs tract runs with integer kernels."""

from __future__ import annotations

import torch
from torch import nn

from .roles import ROLES

OUTPUTS = {name: r.outputs for name, r in ROLES.items()}


class Dense(nn.Module):
    """y = x W^T + b, exported as MatMul + Add."""

    def __init__(self, n_in: int, n_out: int):
        super().__init__()
        lin = nn.Linear(n_in, n_out)
        self.weight = nn.Parameter(lin.weight.detach().clone())
        self.bias = nn.Parameter(lin.bias.detach().clone())

    def forward(self, x):
        return torch.matmul(x, self.weight.t()) + self.bias


def conv_bn(cin, cout, k, stride):
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride=stride, padding=k // 2, bias=False), nn.BatchNorm2d(cout), nn.ReLU())


class CompactCnn(nn.Module):
    """Four strided 3x3 conv + BN + ReLU stages (input/16 spatial), a 1x1 conv that
    squeezes the channels (keeps the layout for regression at a small dense layer), flatten,
    two dense layers. About 10 M MACs and 130 k parameters at 112 px with width 16."""

    def __init__(self, input_size: int, n_out: int, width: int = 16, features: int = 64):
        super().__init__()
        w = width
        self.convs = nn.Sequential(conv_bn(1, w, 3, 2), conv_bn(w, 2 * w, 3, 2), conv_bn(2 * w, 4 * w, 3, 2), conv_bn(4 * w, 6 * w, 3, 2),
                                   conv_bn(6 * w, w, 1, 1))
        s = input_size // 16
        self.fc1 = Dense(w * s * s, features)
        self.act = nn.ReLU()
        self.fc2 = Dense(features, n_out) if n_out else None
        self.features = features

    def embed(self, x):
        return self.act(self.fc1(torch.flatten(self.convs(x), 1)))

    def forward(self, x):
        return self.fc2(self.embed(x))


class BaseCnn(nn.Module):
    """The paper's base architecture: two conv layers and three dense layers."""

    def __init__(self, input_size: int, n_out: int, width: int = 16):
        super().__init__()
        self.convs = nn.Sequential(
            nn.Conv2d(1, 2 * width, 5, padding=2), nn.ReLU(), nn.MaxPool2d(2),
            nn.Conv2d(2 * width, 4 * width, 5, padding=2), nn.ReLU(), nn.MaxPool2d(2))
        s = input_size // 4
        self.fc1 = Dense(4 * width * s * s, 256)
        self.fc2 = Dense(256, 128)
        self.fc3 = Dense(128, n_out)
        self.act = nn.ReLU()
        self.features = 128

    def embed(self, x):
        return self.act(self.fc2(self.act(self.fc1(torch.flatten(self.convs(x), 1)))))

    def forward(self, x):
        return self.fc3(self.embed(x))


class GruStep(nn.Module):
    """One GRU step (PyTorch's gate equations) from MatMul/Add/Sigmoid/Tanh, plus the
    dense head: (features, h) -> (logits, h')."""

    def __init__(self, n_in: int, hidden: int, n_out: int):
        super().__init__()
        self.wx = Dense(n_in, 3 * hidden)
        self.wh = Dense(hidden, 3 * hidden)
        self.head = Dense(hidden, n_out)
        self.hidden = hidden

    def forward(self, x, h):
        gx = self.wx(x)
        gh = self.wh(h)
        n = self.hidden
        r = torch.sigmoid(gx[:, :n] + gh[:, :n])
        z = torch.sigmoid(gx[:, n:2 * n] + gh[:, n:2 * n])
        c = torch.tanh(gx[:, 2 * n:] + r * gh[:, 2 * n:])
        h2 = (1 - z) * c + z * h
        return self.head(h2), h2


class TimeDistributed(nn.Module):
    """The same CNN on every frame (shared weights), a GRU over the frame features and a
    dense head on the last state."""

    def __init__(self, cnn: nn.Module, n_out: int, hidden: int = 64):
        super().__init__()
        self.cnn = cnn
        self.step = GruStep(cnn.features, hidden, n_out)

    def forward(self, x):  # x: (B, T, 1, H, W)
        b, t = x.shape[:2]
        f = self.cnn.embed(x.reshape(b * t, *x.shape[2:])).reshape(b, t, -1)
        h = torch.zeros(b, self.step.hidden, device=x.device)
        out = None
        for k in range(t):
            out, h = self.step(f[:, k], h)
        return out


class Embed(nn.Module):
    """The CNN part of a time-distributed net as its own graph (frame -> features)."""

    def __init__(self, cnn):
        super().__init__()
        self.cnn = cnn

    def forward(self, x):
        return self.cnn.embed(x)


def build(role: str, arch: str, input_size: int, width: int = 16) -> nn.Module:
    n = OUTPUTS[role]
    if ROLES[role].sequence:
        cnn = CompactCnn(input_size, 0, width) if arch == "compact" else BaseCnn(input_size, n, width)
        return TimeDistributed(cnn, n)
    return CompactCnn(input_size, n, width) if arch == "compact" else BaseCnn(input_size, n, width)


def fold_batchnorm(model: nn.Module) -> nn.Module:
    """Folds every Conv2d + BatchNorm2d pair into a biased Conv2d (eval mode)."""
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    for name, mod in model.named_children():
        if isinstance(mod, nn.Sequential):
            layers = list(mod)
            out = []
            i = 0
            while i < len(layers):
                if i + 1 < len(layers) and isinstance(layers[i], nn.Conv2d) and isinstance(layers[i + 1], nn.BatchNorm2d):
                    out.append(fuse_conv_bn_eval(layers[i].eval(), layers[i + 1].eval()))
                    i += 2
                else:
                    out.append(fold_batchnorm(layers[i]))
                    i += 1
            setattr(model, name, nn.Sequential(*out))
        else:
            fold_batchnorm(mod)
    return model


def count_macs(model: nn.Module, input_shape) -> tuple[int, int]:
    """Multiply-accumulates of Conv2d and Dense layers for one input, and parameters."""
    macs = 0

    def conv_hook(m, i, o):
        nonlocal macs
        macs += o.numel() // o.shape[0] * (m.in_channels // m.groups) * m.kernel_size[0] * m.kernel_size[1]

    def dense_hook(m, i, o):
        nonlocal macs
        macs += o.numel() // o.shape[0] * m.weight.shape[1]

    hooks = []
    for m in model.modules():
        if isinstance(m, nn.Conv2d):
            hooks.append(m.register_forward_hook(conv_hook))
        elif isinstance(m, Dense):
            hooks.append(m.register_forward_hook(dense_hook))
    with torch.no_grad():
        model.eval()(torch.zeros(1, *input_shape))
    for h in hooks:
        h.remove()
    return macs, sum(p.numel() for p in model.parameters())
