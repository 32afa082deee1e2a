"""A small U-Net shared between radar and lidar inputs (the paper's siamese embedding network)."""

from __future__ import annotations

import copy
from typing import Literal

import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

PaddingMode = Literal["zeros", "reflect", "replicate", "circular"]  # torch.nn.Conv2d's padding modes


class _Block(nn.Module):
    """Two 3x3 convolutions with batch norm and ReLU."""

    def __init__(self, cin: int, cout: int, padding_mode: PaddingMode) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(cin, cout, 3, padding=1, padding_mode=padding_mode, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True),
            nn.Conv2d(cout, cout, 3, padding=1, padding_mode=padding_mode, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x)


class UNet(nn.Module):
    """U-Net with `levels` resolution levels (the paper's tracking net uses three).

    Input (N, in_ch, H, W) with H and W divisible by 2**(levels-1); output (N, out_ch, H, W).
    `padding_mode="circular"` suits ring x sector images whose width wraps around.
    """

    def __init__(self, in_ch: int = 1, out_ch: int = 1, base: int = 16, levels: int = 3,
                 padding_mode: PaddingMode = "zeros") -> None:
        super().__init__()
        if levels < 1:
            raise ValueError("UNet needs at least one level")
        chans = [base * 2**i for i in range(levels)]
        self.downs = nn.ModuleList()
        cin = in_ch
        for c in chans:
            self.downs.append(_Block(cin, c, padding_mode))
            cin = c
        self.pool = nn.MaxPool2d(2)
        self.ups = nn.ModuleList()
        self.up_blocks = nn.ModuleList()
        for c_skip, c_in in zip(reversed(chans[:-1]), reversed(chans[1:]), strict=True):
            self.ups.append(nn.ConvTranspose2d(c_in, c_skip, 2, stride=2))
            self.up_blocks.append(_Block(2 * c_skip, c_skip, padding_mode))
        self.head = nn.Conv2d(chans[0], out_ch, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = []
        for i, down in enumerate(self.downs):
            if i > 0:
                x = self.pool(x)
            x = down(x)
            skips.append(x)
        x = skips.pop()
        for up, block in zip(self.ups, self.up_blocks, strict=True):
            x = up(x)
            x = block(torch.cat([x, skips.pop()], dim=1))
        return self.head(x)

    def folded(self) -> UNet:
        """An inference copy (eval mode) with each batch norm folded into the convolution before it,
        using the running statistics: the same outputs (to float rounding) with half the layers.
        It replaced a frozen TorchScript trace, which did the same folding but imported sympy and
        torch's compiler stack into every node (~80 MB resident; docs/performance.md)."""
        out = copy.deepcopy(self).eval()
        for block in (*out.downs, *out.up_blocks):
            conv1, bn1, relu1, conv2, bn2, relu2 = block.body
            block.body = nn.Sequential(fuse_conv_bn_eval(conv1, bn1), relu1, fuse_conv_bn_eval(conv2, bn2), relu2)
        return out
