"""Torch twin of ``magjax.models.motion_vae`` and ``magjax.models.vae_losses``.

Key names follow EMAGE (``models/motion_encoder.py`` VQEncoderV5 / VQDecoderV5, ``models/utils/layer.py``
ResBlock, ``models/quantizer.py`` Quantizer, ``models/motion_representation.py`` VAEConv's fc_mu/fc_logvar),
so an EMAGE VQ-VAE state_dict loads into ``PartVAE(quantize=True)`` unchanged.
Tensors are [B, T, C] at the interfaces (as in EMAGE, the convs permute to [B, C, T] inside).
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from magjax.models.configs import LossWeights, MTAVAEConfig, VAEConfig


class CausalConv1d(nn.Conv1d):
    """Kernel-3 Conv1d over the two frames before and none after (zero padding on the left only); the
    state_dict of a plain Conv1d."""

    def __init__(self, cin, cout):
        super().__init__(cin, cout, 3, 1, 0)

    def forward(self, x):
        """[B, C_in, T] -> [B, C_out, T], each output frame from its own and the two before."""
        return super().forward(F.pad(x, (2, 0)))


def _conv(cin, cout, stride=1, causal=False):
    if causal:
        return CausalConv1d(cin, cout)
    return nn.Conv1d(cin, cout, 3, 1, 1) if stride == 1 else nn.Conv1d(cin, cout, 4, 2, 1)


class ResBlock(nn.Module):
    """EMAGE's residual block (``models/utils/layer.py``): conv, LeakyReLU 0.2, conv, added to the input."""

    def __init__(self, channel, causal=False):
        super().__init__()
        self.model = nn.Sequential(_conv(channel, channel, causal=causal), nn.LeakyReLU(0.2),
                                   _conv(channel, channel, causal=causal))

    def forward(self, x):
        """[B, C, T] -> [B, C, T]."""
        return x + self.model(x)


class VQEncoderV5(nn.Module):
    """EMAGE's motion encoder: per layer a conv (stride 2 for the first ``n_down``), LeakyReLU and a residual block."""

    def __init__(self, cfg: VAEConfig, in_dim: int):
        super().__init__()
        layers, c = [], in_dim
        for i in range(cfg.layers):
            layers += [_conv(c, cfg.width, 2 if i < cfg.n_down else 1), nn.LeakyReLU(0.2), ResBlock(cfg.width)]
            c = cfg.width
        self.main = nn.Sequential(*layers)

    def forward(self, x):
        """A part's rot6d (+ extras) [B, T, part_dim] -> features [B, T / 2^n_down, width]."""
        return self.main(x.permute(0, 2, 1)).permute(0, 2, 1)


class VQDecoderV5(nn.Module):
    """EMAGE's motion decoder: an input conv when the code is narrower than the width, two residual blocks, then per
    layer a nearest x2 upsample (for the first ``n_down``) and conv; causal convs for a causal decoder."""

    def __init__(self, cfg: VAEConfig, out_dim: int):
        super().__init__()
        self.n_down = cfg.n_down
        c = cfg.causal_decoder
        layers = [] if cfg.code_dim == cfg.width else [_conv(cfg.code_dim, cfg.width, causal=c)]
        layers += [ResBlock(cfg.width, c), ResBlock(cfg.width, c)]
        for i in range(cfg.layers):
            if i < cfg.n_down:
                layers.append(nn.Upsample(scale_factor=2, mode="nearest"))
            layers += [_conv(cfg.width, cfg.width if i < cfg.layers - 1 else out_dim, causal=c), nn.LeakyReLU(0.2)]
        layers.append(_conv(out_dim, out_dim, causal=c))
        self.main = nn.Sequential(*layers)

    def forward(self, z):
        """Latents [B, T / 2^n_down, code_dim] -> the part [B, T, part_dim]."""
        return self.main(z.permute(0, 2, 1)).permute(0, 2, 1)


class Quantizer(nn.Module):
    """EMAGE's VQ codebook (``embedding``): nearest code, commitment loss with ``beta``, straight-through gradient."""

    def __init__(self, n_e, e_dim, beta):
        super().__init__()
        self.beta = beta
        self.embedding = nn.Embedding(n_e, e_dim)
        self.embedding.weight.data.uniform_(-1.0 / n_e, 1.0 / n_e)

    def forward(self, z):
        """``z`` [B, T, D] -> (quantised [B, T, D] with straight-through gradient, indices [B, T], VQ loss, codebook
        perplexity)."""
        flat = z.reshape(-1, z.shape[-1])
        w = self.embedding.weight
        d = flat.pow(2).sum(1, keepdim=True) + w.pow(2).sum(1) - 2 * flat @ w.t()
        idx = d.argmin(1)
        z_q = self.embedding(idx).view(z.shape)
        loss = torch.mean((z_q - z.detach()) ** 2) + self.beta * torch.mean((z_q.detach() - z) ** 2)
        z_st = z + (z_q - z).detach()
        e_mean = F.one_hot(idx, w.shape[0]).to(z.dtype).mean(0)
        perplexity = torch.exp(-torch.sum(e_mean * torch.log(e_mean + 1e-10)))
        return z_st, idx.view(z.shape[:-1]), loss, perplexity


class PartVAE(nn.Module):
    """One body part's TCN VAE (twin of magjax.models.motion_vae.PartVAE): encoder, then ``fc_mu`` / ``fc_logvar``
    (continuous) or the quantizer (VQ), then the decoder."""

    def __init__(self, cfg: VAEConfig, part_dim: int):
        super().__init__()
        self.cfg = cfg
        self.encoder = VQEncoderV5(cfg, part_dim)
        if cfg.quantize:
            self.quantizer = Quantizer(cfg.codebook_size, cfg.width, cfg.beta)
        else:
            self.fc_mu = nn.Linear(cfg.width, cfg.latent_dim)
            if cfg.variational:
                self.fc_logvar = nn.Linear(cfg.width, cfg.latent_dim)
        self.decoder = VQDecoderV5(cfg, part_dim)

    def forward(self, x, noise=None):
        """``x`` [B, T, part_dim], ``noise`` [B, T', latent_dim] for the reparameterised sample (the mean when None) ->
        a dict: ``latent``, ``recon`` [B, T, part_dim], and ``mu`` / ``logvar`` or the VQ terms."""
        h = self.encoder(x)
        out = {}
        if self.cfg.quantize:
            z, idx, vq_loss, perplexity = self.quantizer(h)
            out.update(vq_loss=vq_loss, perplexity=perplexity, indices=idx)
        else:
            z = out["mu"] = self.fc_mu(h)
            if self.cfg.variational:
                out["logvar"] = self.fc_logvar(h)
                if noise is not None:
                    z = out["mu"] + torch.exp(0.5 * out["logvar"]) * noise
        out["latent"] = z
        out["recon"] = self.decoder(z)
        return out


class AttentionPool(nn.Module):
    """Softmax attention pooling over time (``score``, no bias): [B, T, D] -> [B, D]."""

    def __init__(self, dim):
        super().__init__()
        self.score = nn.Linear(dim, 1, bias=False)

    def forward(self, h):
        """``h`` [B, T, D] -> [B, D]."""
        w = torch.softmax(self.score(h)[..., 0], dim=-1)
        return torch.einsum("bt,btd->bd", w, h)


class ContrastiveHead(nn.Module):
    """A part's alignment head: latents projected to the CLAP embedding width, then attention-pooled per window."""

    def __init__(self, latent_dim, dim):
        super().__init__()
        self.proj = nn.Linear(latent_dim, dim)
        self.pool = AttentionPool(dim)

    def forward(self, latent):
        """``latent`` [B, T', latent_dim] -> embedding [B, embed_dim]."""
        return self.pool(self.proj(latent))


class MTAVAE(nn.Module):
    """Twin of magjax.models.motion_vae.MTAVAE: one ``PartVAE`` per part (``{part}_vae``), their alignment heads
    (``{part}_align``) and the InfoNCE temperature ``logit_scale``."""

    def __init__(self, cfg: MTAVAEConfig):
        super().__init__()
        self.cfg = cfg
        for spec in cfg.specs:
            p = spec.name
            setattr(self, f"{p}_vae", PartVAE(cfg.vae_of(p), spec.dim))
            if cfg.aligned:
                setattr(self, f"{p}_align", ContrastiveHead(cfg.vae.code_dim, cfg.embed_dim))
        init = math.log(1.0 / cfg.temperature)
        if cfg.aligned and cfg.learn_temperature:
            self.logit_scale = nn.Parameter(torch.tensor(init, dtype=torch.float32))
        else:
            self.register_buffer("logit_scale", torch.tensor(init, dtype=torch.float32), persistent=False)

    def forward(self, parts, noise=None):
        """``parts`` {part: [B, T, part_dim]}, ``noise`` {part: [B, T', latent_dim]} or None -> {part: ``PartVAE``
        outputs (+ ``z_m`` when aligned)}, and ``logit_scale``."""
        out = {}
        for p in self.cfg.parts:
            o = getattr(self, f"{p}_vae")(parts[p], None if noise is None else noise[p])
            if self.cfg.aligned:
                o["z_m"] = getattr(self, f"{p}_align")(o.get("mu", o["latent"]))
            out[p] = o
        if self.cfg.aligned:
            out["logit_scale"] = self.logit_scale
        return out


# ------------------------------------------------------------------------------------------- losses
def rot6d_to_matrix(d6):
    """Rotation matrices [..., 3, 3] of 6-D rotations [..., 6] (Gram-Schmidt of the two columns, EMAGE's rows)."""
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = a1 / a1.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    a2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = a2 / a2.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    return torch.stack([b1, b2, torch.cross(b1, b2, dim=-1)], dim=-2)


def geodesic_distance(r1, r2):
    """The angle (radians) between rotations ``r1`` and ``r2`` [..., 3, 3] -> [...], by atan2 (stable near 0 and pi)."""
    rel = r1 @ r2.transpose(-1, -2)
    cos = (rel[..., 0, 0] + rel[..., 1, 1] + rel[..., 2, 2] - 1.0) * 0.5
    vee = torch.stack([rel[..., 2, 1] - rel[..., 1, 2], rel[..., 0, 2] - rel[..., 2, 0], rel[..., 1, 0] - rel[..., 0, 1]], -1)
    return torch.atan2(0.5 * vee.norm(dim=-1), cos)


def _matrices(x):
    return rot6d_to_matrix(x.reshape(*x.shape[:-1], x.shape[-1] // 6, 6))


def rotation_terms(gt, pred):
    """A part's rotation losses of ``gt`` / ``pred`` [B, T, 6J]: geodesic reconstruction, velocity and acceleration L1
    of the matrices."""
    rg, rp = _matrices(gt), _matrices(pred)
    dg, dp = torch.diff(rg, dim=1), torch.diff(rp, dim=1)
    return {
        "rec": geodesic_distance(rp, rg).mean(),
        "vel": (dp - dg).abs().mean(),
        "acc": (torch.diff(dp, dim=1) - torch.diff(dg, dim=1)).abs().mean(),
    }


def root_terms(gt, pred, part):
    """The extra channels' losses of ``part``: translation and its velocity, foot contact, and the face's coefficients
    with their velocity and acceleration."""
    k, out = part.rot_dim, {}
    if part.translation:
        tg, tp = gt[..., k:k + 3], pred[..., k:k + 3]
        out["trans"] = (tp - tg).abs().mean()
        out["trans_vel"] = (torch.diff(tp, dim=1) - torch.diff(tg, dim=1)).abs().mean()
        k += 3
    if part.contact:
        out["contact"] = ((pred[..., k:k + 4] - gt[..., k:k + 4]) ** 2).mean()
        k += 4
    if part.expressions:
        eg, ep = gt[..., k:], pred[..., k:]
        dg, dp = torch.diff(eg, dim=1), torch.diff(ep, dim=1)
        out["expressions"] = ((ep - eg) ** 2).mean()
        out["expressions_vel"] = (dp - dg).abs().mean()
        out["expressions_acc"] = (torch.diff(dp, dim=1) - torch.diff(dg, dim=1)).abs().mean()
    return out


def kl_divergence(mu, logvar):
    """KL to the standard normal of ``mu`` / ``logvar`` [B, T, D], summed over D and averaged over the rest."""
    return (0.5 * (mu**2 + logvar.exp() - 1.0 - logvar)).sum(-1).mean()


def info_nce(z_m, z_x, logit_scale):
    """Symmetric InfoNCE of motion embeddings ``z_m`` [B, E] against ``z_x`` [B, E] at temperature
    exp(-``logit_scale``): (motion-to-x, x-to-motion)."""
    z_m = z_m / z_m.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    z_x = z_x / z_x.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    logits = logit_scale.exp() * z_m @ z_x.t()
    labels = torch.arange(z_m.shape[0])
    return F.cross_entropy(logits, labels), F.cross_entropy(logits.t(), labels)


def mtavae_loss(outputs, batch, *, parts, weights: LossWeights, align_audio: bool, align_text: bool):
    """The MTA-VAE loss (twin of magjax.models.vae_losses.mtavae_loss): every part's weighted terms summed; returns
    (total, {``part/term``: value, ``total``})."""
    metrics, total = {}, 0.0
    for spec in parts:
        p = spec.name
        gt, o = batch[p], outputs[p]
        pred, k = o["recon"], spec.rot_dim
        terms = rotation_terms(gt[..., :k], pred[..., :k])
        terms.update(root_terms(gt, pred, spec))
        if "logvar" in o:
            terms["kl"] = kl_divergence(o["mu"], o["logvar"])
        if "vq_loss" in o:
            terms["vq"] = o["vq_loss"]
        if align_audio:
            terms["m2a"], terms["a2m"] = info_nce(o["z_m"], batch["clap_audio"], outputs["logit_scale"])
        if align_text:
            terms["m2t"], terms["t2m"] = info_nce(o["z_m"], batch["clap_text"], outputs["logit_scale"])
        for name, value in terms.items():
            weight = weights.contrastive if name in ("m2a", "a2m", "m2t", "t2m") else getattr(weights, name)
            total = total + weight * value
            metrics[f"{p}/{name}"] = value
    metrics["total"] = total
    return total, metrics
