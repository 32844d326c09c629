"""int8 linear layers, for CPUs without fast bf16 (`dtype="int8"`).

Each nn.Linear of the UNet's transformer blocks (attention and feed-forward: nearly all the UNet's
linear work; the timestep embeddings stay fp32) becomes an Int8Linear: its weight quantized once,
symmetric int8 per output channel; its input quantized on the fly over each sample's own range,
then multiplied by fbgemm's int8 kernels with int32 sums (torch.ops.quantized.linear_dynamic;
7-bit activations on x86, as fbgemm needs without VNNI), the result fp32. Per sample, so that a
request's quantization never depends on what else shares its batch. Convolutions, norms and
attention's own products stay fp32. The official UNet's linear weights shrink from 0.66 GB to
0.17 GB; at 256² on a 2-core AVX2 EPYC its material ran 1.3x faster than fp32 (docs/model.md).
"""

from __future__ import annotations

import warnings

import torch
from torch import nn

from .layers import BasicTransformerBlock


class Int8Linear(nn.Module):
    """nn.Linear's forward on int8 weights; the fp32 weight is not kept."""

    def __init__(self, linear: nn.Linear):
        super().__init__()
        weight = linear.weight.detach().float()
        scale = (weight.abs().amax(dim=1) / 127).clamp(min=1e-12).double()
        zero = torch.zeros(weight.shape[0], dtype=torch.long)
        with warnings.catch_warnings():  # torch's own notice that quantized tensors will go, not the user's
            warnings.filterwarnings("ignore", "torch.quantize_per_tensor, torch.quantize_per_channel")
            qweight = torch.quantize_per_channel(weight, scale, zero, 0, torch.qint8)
        bias = None if linear.bias is None else linear.bias.detach().float()
        self.in_features, self.out_features = linear.in_features, linear.out_features
        self._packed = torch.ops.quantized.linear_prepack(qweight, bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        flat = x.float().reshape(x.shape[0], -1, self.in_features)  # (B, tokens, in)
        out = torch.cat([torch.ops.quantized.linear_dynamic(s, self._packed, True) for s in flat.split(1)])
        return out.reshape(*x.shape[:-1], self.out_features)

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, out_features={self.out_features}, int8"


def transformer_linears(module: nn.Module) -> dict[str, nn.Linear]:
    """{name: layer} of the nn.Linear layers in `module`'s transformer blocks, named as in its state dict."""
    blocks = {name: m for name, m in module.named_modules() if isinstance(m, BasicTransformerBlock)}
    return {f"{name}.{sub}": m for name, block in blocks.items() for sub, m in block.named_modules()
            if type(m) is nn.Linear}


def quantize_linears(module: nn.Module) -> int:
    """Replaces every nn.Linear of `module`'s transformer blocks by an Int8Linear, one at a time
    (each fp32 weight is freed as its layer is replaced, unless held elsewhere). -> how many."""
    linears = transformer_linears(module)
    for name, linear in linears.items():
        parent, _, attr = name.rpartition(".")
        setattr(module.get_submodule(parent), attr, Int8Linear(linear))
    return len(linears)


def int8_available() -> bool:
    """Whether this torch build has the int8 kernels (fbgemm or oneDNN on x86, qnnpack on ARM) and
    the quantized tensors they take (deprecated in torch 2.13, whose notice says they will go)."""
    engines = [e for e in torch.backends.quantized.supported_engines if e != "none"]
    return bool(engines) and hasattr(torch, "quantize_per_channel") and hasattr(torch.ops.quantized, "linear_dynamic")
