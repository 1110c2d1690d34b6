"""Torch twin of ``magjax.models.layers``, ``magjax.models.fusion`` and ``magjax.models.mar`` (timm/MAR key
names: ``blocks.{i}.norm1``, ``attn.qkv``, ``attn.proj``, ``mlp.fc1``, ``mlp.fc2``; MAR's ``z_proj``,
``z_proj_ln``, ``mask_token``, ``fake_latent``, ``*_pos_embed_learned``, ``decoder_embed``). Masks and
condition dropout are inputs, as in the Flax modules."""

from __future__ import annotations

import dataclasses
import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from magjax.features.text import PAD
from magjax.models.configs import FusionConfig, MMAGConfig
from magjax.models.layers import sincos_positions
from magjax.torch_ref.diffloss import SimpleMLPAdaLN


class Attention(nn.Module):
    """timm's multi-head attention (``qkv``, ``proj``), or cross-attention with ``q`` and ``kv`` projections
    (``cross``)."""

    def __init__(self, width, heads, cross=False):
        super().__init__()
        self.heads = heads
        if cross:
            self.q, self.kv = nn.Linear(width, width), nn.Linear(width, 2 * width)
        else:
            self.qkv = nn.Linear(width, 3 * width)
        self.proj = nn.Linear(width, width)

    def forward(self, x, mask=None, kv=None):
        """``x`` [B, S, W] -> [B, S, W]; ``mask`` [B or 1, 1, S, S_kv] bool, True where a query may attend; ``kv`` [B,
        S_kv, W] for cross-attention."""
        b, s, d = x.shape
        h, dh = self.heads, d // self.heads
        if kv is None:
            q, k, v = self.qkv(x).chunk(3, dim=-1)
        else:
            q = self.q(x)
            k, v = self.kv(kv).chunk(2, dim=-1)
        split = lambda t: t.reshape(b, t.shape[1], h, dh).transpose(1, 2)
        q, k, v = split(q), split(k), split(v)
        logits = q @ k.transpose(-1, -2) / math.sqrt(dh)
        if mask is not None:
            logits = logits.masked_fill(~mask, torch.finfo(logits.dtype).min)
        out = torch.softmax(logits, dim=-1) @ v
        return self.proj(out.transpose(1, 2).reshape(b, s, d))


class Mlp(nn.Module):
    """timm's MLP: ``fc1``, exact GELU, ``fc2``."""

    def __init__(self, width, hidden):
        super().__init__()
        self.fc1, self.fc2 = nn.Linear(width, hidden), nn.Linear(hidden, width)

    def forward(self, x):
        """[..., W] -> [..., W]."""
        return self.fc2(F.gelu(self.fc1(x)))


class Block(nn.Module):
    """A pre-norm transformer block (``norm1``, ``attn``, ``norm2``, ``mlp``; ``norm_kv`` for cross-attention)."""

    def __init__(self, width, heads, mlp_ratio=4.0, cross=False):
        super().__init__()
        self.norm1 = nn.LayerNorm(width, eps=1e-6)
        if cross:
            self.norm_kv = nn.LayerNorm(width, eps=1e-6)
        self.attn = Attention(width, heads, cross)
        self.norm2 = nn.LayerNorm(width, eps=1e-6)
        self.mlp = Mlp(width, int(width * mlp_ratio))

    def forward(self, x, mask=None, kv=None):
        """``x`` [B, S, W] -> [B, S, W]; ``mask`` as ``Attention``'s; ``kv`` [B, S_kv, W] (normalised by ``norm_kv``).
        """
        x = x + self.attn(self.norm1(x), mask, None if kv is None else self.norm_kv(kv))
        return x + self.mlp(self.norm2(x))


def window_mask(buffer, length, window):
    """[1, 1, N, N] bool with N = buffer + length: tokens within ``window`` of each other, and every pair touching the
    buffer."""
    i = torch.arange(buffer + length)
    return (((i[:, None] - i[None, :]).abs() <= window) | (i[:, None] < buffer) | (i[None, :] < buffer))[None, None]


def band_mask(length, window):
    """[1, 1, L, L] bool: positions within ``window`` of each other (the fusion block's local cross-attention)."""
    i = torch.arange(length)
    return ((i[:, None] - i[None, :]).abs() <= window)[None, None]


class Fusion(nn.Module):
    """Twin of magjax.models.fusion: the HGAT block (low-level audio, HuBERT by local cross-attention, words, merged by
    self-attention) or the MLP baseline."""

    def __init__(self, cfg: FusionConfig):
        super().__init__()
        self.cfg = cfg
        if cfg.text:
            self.word_embed = nn.Embedding(cfg.vocab_size, cfg.text_dim)
        if cfg.kind == "mlp":
            n_in = cfg.low_dim + cfg.hubert_dim + (cfg.text_dim if cfg.text else 0)
            self.mlp = nn.Sequential(nn.Linear(n_in, cfg.width), nn.GELU(), nn.Linear(cfg.width, cfg.width))
            return
        self.low_proj = nn.Linear(cfg.low_dim, cfg.width)
        if cfg.hubert_dim:
            self.hubert_proj = nn.Linear(cfg.hubert_dim, cfg.width)
            self.local_attn = Block(cfg.width, cfg.heads, cross=True)
        self.audio_down = nn.Linear(cfg.width, cfg.width)
        if cfg.text:
            self.text_up = nn.Linear(cfg.text_dim, cfg.width)
        self.merge = nn.ModuleList([Block(cfg.width, cfg.heads) for _ in range(cfg.layers)])
        self.norm = nn.LayerNorm(cfg.width, eps=1e-6)

    def forward(self, low, hubert=None, word_ids=None):
        """``low`` [B, L, low_dim], ``hubert`` [B, L, hubert_dim], ``word_ids`` [B, L] long -> condition [B, L, width].
        """
        cfg = self.cfg
        text = self.word_embed(word_ids) if cfg.text else None
        if cfg.kind == "mlp":
            feats = [low] + ([hubert] if cfg.hubert_dim else []) + ([text] if text is not None else [])
            return self.mlp(torch.cat(feats, dim=-1))
        a = self.low_proj(low)
        if cfg.hubert_dim:
            a = self.local_attn(a, band_mask(low.shape[1], cfg.local_window), kv=self.hubert_proj(hubert))
        x = self.audio_down(a)
        if text is not None:
            x = x + self.text_up(text)
        if cfg.positions == "sincos":
            x = x + torch.as_tensor(sincos_positions(x.shape[1], cfg.width), dtype=x.dtype)
        for blk in self.merge:
            x = blk(x)
        return self.norm(x)


class MMAG(nn.Module):
    """Twin of magjax.models.mar.MMAG: MAR's encoder-decoder over a window's latent tokens, conditioned per frame by the
    fusion block and by the speaker in the buffer, with the per-token head ``head``."""

    def __init__(self, cfg: MMAGConfig):
        super().__init__()
        self.cfg = cfg
        w, n = cfg.width, cfg.length + cfg.buffer
        self.fusion = Fusion(cfg.fusion)
        self.z_proj = nn.Linear(cfg.token_dim, w)
        self.cond_enc, self.cond_dec = nn.Linear(cfg.fusion.width, w), nn.Linear(cfg.fusion.width, w)
        self.speaker_embed = nn.Embedding(cfg.num_speakers, w)
        self.fake_latent = nn.Parameter(torch.zeros(1, w))
        self.mask_token = nn.Parameter(torch.zeros(1, 1, w))
        self.encoder_pos_embed_learned = nn.Parameter(torch.zeros(1, n, w))
        self.decoder_pos_embed_learned = nn.Parameter(torch.zeros(1, n, w))
        self.diffusion_pos_embed_learned = nn.Parameter(torch.zeros(1, cfg.length, w))
        self.z_proj_ln = nn.LayerNorm(w, eps=1e-6)
        self.encoder_blocks = nn.ModuleList([Block(w, cfg.heads) for _ in range(cfg.enc_depth)])
        self.encoder_norm = nn.LayerNorm(w, eps=1e-6)
        self.decoder_embed = nn.Linear(w, w)
        self.decoder_blocks = nn.ModuleList([Block(w, cfg.heads) for _ in range(cfg.dec_depth)])
        self.decoder_norm = nn.LayerNorm(w, eps=1e-6)
        self.head = SimpleMLPAdaLN(dataclasses.replace(cfg.diffloss, token_dim=cfg.token_dim, cond_dim=w))
        if cfg.part_hints:
            self.part_embed = nn.Linear(cfg.n_parts, w, bias=False)

    def condition(self, low, hubert=None, word_ids=None):
        """The fusion block's per-frame condition [B, L, fusion width] of the window's features."""
        return self.fusion(low, hubert, word_ids)

    def forward(self, tokens, mask, cond, speaker, drop, given=None, visible_only: bool = True):
        """Position outputs [B, L, W] of ``tokens`` [B, L, C] with ``mask`` [B, L] bool hidden. The encoder runs
        over the buffer and the visible tokens only, as MAR's ``forward_mae_encoder`` drops the masked ones
        (rows with unequal visible counts padded to the most, the padding key-masked); ``visible_only=False``
        runs it over every position with the hidden ones key-masked (the same outputs, more work)."""
        cfg = self.cfg
        b = tokens.shape[0]
        keep = (~drop).float()[:, None, None]
        spk = torch.where(drop[:, None], self.fake_latent, self.speaker_embed(speaker))
        buf = spk[:, None, :].expand(b, cfg.buffer, cfg.width)
        if cfg.part_hints:  # partly given hidden tokens: their given parts' channels and which parts (magjax's MMAG)
            given = torch.zeros(*mask.shape, cfg.n_parts, dtype=torch.bool) if given is None else given & mask[..., None]
            channels = given.repeat_interleave(cfg.token_dim // given.shape[-1], dim=-1)
            tokens = tokens.masked_fill(mask[..., None] & ~channels, 0.0)
            x = self.z_proj(tokens) + self.part_embed(given.float()) + keep * self.cond_enc(cond)
            mask = mask & ~given.any(-1)
        else:
            x = self.z_proj(tokens) + keep * self.cond_enc(cond)
        x = x.masked_fill(mask[..., None], 0.0)
        x = self.z_proj_ln(torch.cat([buf, x], dim=1) + self.encoder_pos_embed_learned)
        valid = torch.cat([torch.ones(b, cfg.buffer, dtype=torch.bool), ~mask], dim=1)
        local = window_mask(cfg.buffer, cfg.length, cfg.attn_window) if cfg.attn_window > 0 else None
        if visible_only:
            x = self._encode_visible(x, valid, local)
        else:
            attn = valid[:, None, None, :].expand(b, 1, valid.shape[1], valid.shape[1])
            if local is not None:
                attn = attn & local
            for blk in self.encoder_blocks:
                x = blk(x, attn)
        x = self.decoder_embed(self.encoder_norm(x))
        hidden = torch.cat([torch.zeros(b, cfg.buffer, dtype=torch.bool), mask], dim=1)
        x = torch.where(hidden[..., None], self.mask_token.expand_as(x), x)
        x = torch.cat([x[:, : cfg.buffer], x[:, cfg.buffer:] + keep * self.cond_dec(cond)], dim=1)
        x = x + self.decoder_pos_embed_learned
        for blk in self.decoder_blocks:
            x = blk(x, local)
        return self.decoder_norm(x)[:, cfg.buffer:] + self.diffusion_pos_embed_learned

    def _encode_visible(self, x, valid, local):
        """The encoder blocks over the positions ``valid`` [B, N] holds (each row's in order, padded to the most
        any row has), scattered back to [B, N, W]; the positions left out keep their input (the decoder
        replaces them by the mask token)."""
        b, n, w = x.shape
        m = int(valid.sum(1).max())
        order = torch.argsort((~valid).to(torch.int8), dim=1, stable=True)[:, :m]  # [B, m]: visible positions first
        keys = torch.gather(valid, 1, order)  # [B, m]: False on a row's padding
        attn = keys[:, None, None, :].expand(b, 1, m, m)
        if local is not None:
            attn = attn & local[0, 0][order[:, :, None], order[:, None, :]][:, None]
        xv = torch.gather(x, 1, order[..., None].expand(b, m, w))
        for blk in self.encoder_blocks:
            xv = blk(xv, attn)
        keep = keys[..., None].expand(b, m, w)
        return x.scatter(1, order[..., None].expand(b, m, w), torch.where(keep, xv, torch.gather(x, 1, order[..., None].expand(b, m, w))))

    def denoise(self, x, t, z, interval=None):
        """The head on rows: ``x`` [N, C] noisy tokens, ``t`` [N] network times, ``z`` [N, W] position outputs,
        ``interval`` [N] (MeanFlow) -> [N, out]."""
        return self.head(x, t, z, interval)


def training_loss(model: MMAG, vae, diffusion, batch: dict, draws: dict, *, parts, latent_scale, diffusion_mul: int,
                  latent_shift=0.0, feature_shift=0.0, feature_scale=1.0):
    """Stage 2's loss (MAR's recipe) with the step's randomness given (``MMAGTask.draws``' layout: ``mask``
    [B, L] bool, ``drop`` [B] bool, ``text_drop`` [B] bool (optional: words of those rows replaced by PAD),
    ``t`` [B*L*mul] long (a flow head's: float times), ``noise`` [B*L*mul, C]): frozen VAE latents
    (``(encoder means - latent_shift) * latent_scale``, floats or [C]), the low-level audio features
    standardised (``(cat(mfcc, onset_amp) - feature_shift) * feature_scale``), the transformer, rows repeated
    ``diffusion_mul`` times, the loss of the head (``diffusion``: ``TorchDiffusion``, or ``TorchFlow`` for a flow head)
    averaged over the hidden tokens."""
    with torch.no_grad():
        x = torch.stack([getattr(vae, f"{p}_vae").fc_mu(getattr(vae, f"{p}_vae").encoder(batch[p])) for p in parts], 2)
        shift, scale = (torch.as_tensor(v, dtype=x.dtype) for v in (latent_shift, latent_scale))
        x = (x.reshape(x.shape[0], x.shape[1], -1) - shift) * scale
    b, l = x.shape[:2]
    low = torch.cat([batch["mfcc"], batch["onset_amp"]], -1)
    low = (low - torch.as_tensor(feature_shift, dtype=low.dtype)) * torch.as_tensor(feature_scale, dtype=low.dtype)
    words = batch.get("word_ids")
    if words is not None and "text_drop" in draws:
        words = torch.where(draws["text_drop"][:, None], torch.full_like(words, PAD), words)
    cond = model.condition(low, batch.get("hubert"), words)
    given = draws.get("given")  # [B, P]: parts given on every hidden token of those rows (part_hints models)
    given = None if given is None else given[:, None, :].expand(b, l, given.shape[-1])
    z = model(x, draws["mask"], cond, batch["speaker"], draws["drop"], given=given)
    rows = lambda a: torch.repeat_interleave(a.reshape(b * l, -1), diffusion_mul, dim=0)
    x0, zr, m = rows(x), rows(z), rows(draws["mask"].float())[:, 0]
    t, noise = draws["t"], draws["noise"]
    if "r" in draws:  # MeanFlow: the head's average velocity over [r, t]
        head = lambda x_t, tt, rr: model.denoise(x_t, diffusion.network_time(tt), zr, diffusion.network_time(tt - rr))
        per_row = diffusion.meanflow_loss(head, x0, noise, t, draws["r"])
    else:
        out = model.denoise(diffusion.q_sample(x0, t, noise), diffusion.network_time(t), zr)
        per_row = diffusion.training_loss(out, x0, t, noise)
    return (per_row * m).sum() / m.sum().clamp_min(1.0)

