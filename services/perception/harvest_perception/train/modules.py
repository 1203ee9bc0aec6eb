"""Global Attention Module (GAM) of the GDA-YOLO11 paper, eqs. (1)-(4).

The paper's GAM applies channel attention and then spatial attention multiplicatively, inside a residual
framework:

    F2 = M_C(F1) * F1                                   (1)
    F3 = M_S(F2) * F2                                   (2)
    M_C(F1) = sigmoid(MLP(AvgPool(F1)) + MLP(MaxPool(F1)))   (3, shared two-layer 1x1-conv MLP, reduction 16)
    M_S(X) = sigmoid(conv7x7(Concat[mean_c(X), max_c(X)]))   (4)
    out = F1 + F3                                        (residual path)
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["GAM", "ChannelAttention", "SpatialAttention"]


class ChannelAttention(nn.Module):
    """Channel attention map M_C (eq. 3): a shared 1x1-conv MLP over global average and max pooling."""

    def __init__(self, channels: int, reduction: int = 16) -> None:
        super().__init__()
        if channels < 1 or reduction < 1:
            raise ValueError(f"channels and reduction must be >= 1, got channels={channels}, reduction={reduction}")
        hidden = max(channels // reduction, 1)
        self.mlp = nn.Sequential(
            nn.Conv2d(channels, hidden, 1, bias=False),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden, channels, 1, bias=False),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Return the (B, C, 1, 1) attention map in [0, 1]."""
        z_avg = torch.mean(x, dim=(2, 3), keepdim=True)
        z_max = torch.amax(x, dim=(2, 3), keepdim=True)
        return torch.sigmoid(self.mlp(z_avg) + self.mlp(z_max))


class SpatialAttention(nn.Module):
    """Spatial attention map M_S (eq. 4): a k x k conv over the channel-wise average and max maps."""

    def __init__(self, kernel_size: int = 7) -> None:
        super().__init__()
        if kernel_size % 2 != 1:
            raise ValueError(f"kernel_size must be odd, got {kernel_size}")
        self.conv = nn.Conv2d(2, 1, kernel_size, padding=kernel_size // 2, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Return the (B, 1, H, W) attention map in [0, 1]."""
        d = torch.cat((torch.mean(x, dim=1, keepdim=True), torch.amax(x, dim=1, keepdim=True)), dim=1)
        return torch.sigmoid(self.conv(d))


class GAM(nn.Module):
    """Channel then spatial attention with a residual path; keeps the input shape (C, H, W).

    Ultralytics' ``parse_model`` passes the YAML arguments of an unregistered module verbatim and takes the output
    channels equal to the input channels, so the YAML row must give the actual (width-scaled) channel count:
    ``[-1, 1, GAM, [256]]`` for a 256-channel feature map of the n scale.
    """

    def __init__(self, c1: int, reduction: int = 16, kernel_size: int = 7) -> None:
        super().__init__()
        self.c1 = c1
        self.channel_attention = ChannelAttention(c1, reduction)
        self.spatial_attention = SpatialAttention(kernel_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not torch.jit.is_tracing() and x.shape[1] != self.c1:  # the ONNX trace has fixed shapes anyway
            raise ValueError(f"GAM built for {self.c1} channels got an input with {x.shape[1]}")
        f2 = self.channel_attention(x) * x
        f3 = self.spatial_attention(f2) * f2
        return x + f3
