"""Torch twin of ``magjax.models.fgd_encoder`` with EMAGE's state_dict layout (``VAESKConv``:
``encoder.layers.{i}.0.residual.0.{weight,bias,mask}``, ``...residual.1`` GroupNorm,
``...shortcut.{weight,bias,mask}``, ``...common.0.weight`` pooling where a layer pools,
``decoder.main.*`` of VQDecoderV3, ``fc_mu``/``fc_logvar``), so EMAGE's ``AESKConv_240_100.bin`` loads
with ``load_state_dict(strict=True)``. Interfaces are [B, T, C]; convs run on [B, C, T] inside.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from magjax.body.skeleton import PARENTS
from magjax.models.configs import FGDConfig
from magjax.models.fgd_encoder import LayerTopology, encoder_topology


class SkeletonConv(nn.Module):
    """EMAGE's skeleton convolution: a Conv1d whose weight is masked so each edge's channels see only its neighbours'
    (``weight``, ``bias``, ``mask``)."""

    def __init__(self, topo: LayerTopology, kernel: int, stride: int, padding: int):
        super().__init__()
        e = len(topo.edges)
        mask = torch.from_numpy(topo.conv_mask(kernel)).permute(2, 1, 0).contiguous()  # [out, in, k]
        self.weight = nn.Parameter(torch.randn(e * topo.c_out, e * topo.c_in, kernel) * 0.1 * mask)
        self.bias = nn.Parameter(torch.zeros(e * topo.c_out))
        self.mask = nn.Parameter(mask, requires_grad=False)
        self.stride, self.padding = stride, padding

    def forward(self, x):  # [B, C, T]
        """[B, E c_in, T] -> [B, E c_out, T / stride], zero-padded by ``padding`` on both sides."""
        return F.conv1d(F.pad(x, (self.padding, self.padding)), self.weight * self.mask, self.bias, self.stride)


class Pool(nn.Module):
    """The skeleton pooling of a layer that merges edges: a fixed [E' c, E c] matrix (``weight``, not trained)."""

    def __init__(self, topo: LayerTopology):
        super().__init__()
        self.weight = nn.Parameter(torch.from_numpy(topo.pool_matrix()), requires_grad=False)

    def forward(self, x):  # [B, E c, T] -> [B, E' c, T]
        """[B, E c, T] -> [B, E' c, T]."""
        return torch.matmul(self.weight, x)


class SkeletonResidual(nn.Module):
    """One encoder layer: masked conv (kernel 4, stride 2) + GroupNorm, plus a strided 1x1 masked shortcut, then pooling
    (where the layer pools) and tanh."""

    def __init__(self, topo: LayerTopology):
        super().__init__()
        self.residual = nn.Sequential(SkeletonConv(topo, 4, 2, 1), nn.GroupNorm(10, len(topo.edges) * topo.c_out))
        self.shortcut = SkeletonConv(topo, 1, 2, 0)
        self.common = nn.Sequential(*([Pool(topo)] if topo.pooled else []), nn.Tanh())

    def forward(self, x):
        """[B, E c_in, T] -> [B, E' c_out, T / 2]."""
        return self.common(self.residual(x) + self.shortcut(x))


class LocalEncoder(nn.Module):
    """EMAGE's skeleton-aware encoder (``encoder.layers.{i}.0``), four halvings of time."""

    def __init__(self, cfg: FGDConfig, parents=PARENTS):
        super().__init__()
        self.layers = nn.ModuleList(nn.Sequential(SkeletonResidual(t)) for t in encoder_topology(cfg, parents))

    def forward(self, x):  # [B, T, 330] -> [B, T/16, 240]
        """Poses [B, T, 330] (rot6d, 55 joints) -> features [B, T / 16, 240]."""
        x = x.permute(0, 2, 1)
        for layer in self.layers:
            x = layer(x)
        return x.permute(0, 2, 1)


class ResBlock(nn.Module):
    """A residual block of VQDecoderV3: conv 3, LeakyReLU 0.2, conv 3, added to the input."""

    def __init__(self, c):
        super().__init__()
        self.model = nn.Sequential(nn.Conv1d(c, c, 3, 1, 1), nn.LeakyReLU(0.2), nn.Conv1d(c, c, 3, 1, 1))

    def forward(self, x):
        """[B, C, T] -> [B, C, T]."""
        return x + self.model(x)


class VQDecoderV3(nn.Module):
    """EMAGE's decoder of the evaluator's autoencoder: two residual blocks, then per layer a nearest x2 upsample and
    conv."""

    def __init__(self, cfg: FGDConfig):
        super().__init__()
        chans = [cfg.length] * cfg.layers + [cfg.in_dim]
        layers = [ResBlock(cfg.length), ResBlock(cfg.length)]
        for i in range(cfg.layers):
            layers += [nn.Upsample(scale_factor=2, mode="nearest"), nn.Conv1d(chans[i], chans[i + 1], 3, 1, 1), nn.LeakyReLU(0.2)]
        layers.append(nn.Conv1d(cfg.in_dim, cfg.in_dim, 3, 1, 1))
        self.main = nn.Sequential(*layers)

    def forward(self, z):  # [B, T/16, 240] -> [B, T, 330]
        """Latents [B, T / 16, 240] -> poses [B, T, 330]."""
        return self.main(z.permute(0, 2, 1)).permute(0, 2, 1)


class VAESKConv(nn.Module):
    """EMAGE's FGD autoencoder (``AESKConv_240_100.bin``'s keys): the encoder whose features FGD compares, its decoder
    and the unused VAE heads ``fc_mu`` / ``fc_logvar``."""

    def __init__(self, cfg: FGDConfig = FGDConfig(), parents=PARENTS):
        super().__init__()
        self.encoder = LocalEncoder(cfg, parents)
        self.decoder = VQDecoderV3(cfg)
        self.fc_mu = nn.Linear(cfg.length, cfg.length)
        self.fc_logvar = nn.Linear(cfg.length, cfg.length)

    def map2latent(self, x):
        """FGD's features: poses [B, T, 330] -> [B, T / 16, 240]."""
        return self.encoder(x)

    def forward(self, x):
        """The reconstruction: poses [B, T, 330] -> [B, T, 330]."""
        return self.decoder(self.encoder(x))
