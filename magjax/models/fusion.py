"""HGAT, the hybrid-granularity audio-text fusion block (paper section 3.3), and its ablations.

Dimension legend: B batch, T frames, D width, Fl low-level audio dims (MFCC + onset/amplitude),
Fh HuBERT dims, V vocabulary, E word-vector width.

``hgat``: low-level audio (MFCC, onset/amplitude) and HuBERT are each projected to D and fused by local
attention (low-level queries attend to HuBERT frames within +-``local_window`` frames), the audio stream
is projected down to D and the word vectors (fastText) up to D, and the sum, with sine-cosine positions
of the frames (``positions="sincos"``), is merged by self-attention. Without positions (``"none"``, which
checkpoints without the field load as) attention is blind to time order: a frame cannot tell that an
accent was 5 frames ago, which is what places a gesture's beat on it.
``mlp``: the paper's "without HGAT" ablation, one MLP over the concatenated per-frame features.
``hubert_dim = 0`` drops the HuBERT branch; ``text = False`` drops the text branch (the "w/o text" row).
"""

from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp

from magjax.models.configs import FusionConfig
from magjax.models.layers import Block, band_mask, layer_norm, sincos_positions

_xavier = nn.initializers.xavier_uniform()




class Fusion(nn.Module):
    """``(low [B, T, Fl], hubert [B, T, Fh] | None, word_ids [B, T] | None) -> [B, T, D]``."""

    cfg: FusionConfig
    dtype: jnp.dtype = jnp.float32  # compute dtype (params float32; see magjax.models.layers)

    @nn.compact
    def __call__(self, low, hubert=None, word_ids=None):
        """``low`` [B, L, low_dim], ``hubert`` [B, L, hubert_dim] (when configured), ``word_ids`` [B, L] int (when
        ``text``) -> the per-frame condition [B, L, width]."""
        cfg, dt = self.cfg, self.dtype
        dense = lambda name: nn.Dense(cfg.width, kernel_init=_xavier, name=name, dtype=dt)
        text = None
        if cfg.text:
            emb = nn.Embed(cfg.vocab_size, cfg.text_dim, embedding_init=nn.initializers.normal(cfg.text_dim**-0.5),
                           name="word_embed", dtype=dt)(word_ids)
            text = emb
        if cfg.kind == "mlp":
            feats = [low] + ([hubert] if cfg.hubert_dim else []) + ([text.astype(low.dtype)] if text is not None else [])
            h = dense("mlp_0")(jnp.concatenate(feats, axis=-1))
            return dense("mlp_2")(nn.gelu(h, approximate=False))
        a = dense("low_proj")(low)
        if cfg.hubert_dim:
            hi = dense("hubert_proj")(hubert)
            a = Block(cfg.width, cfg.heads, dtype=dt, name="local_attn")(a, band_mask(low.shape[1], cfg.local_window), kv=hi)
        x = dense("audio_down")(a)
        if text is not None:
            x = x + dense("text_up")(text)
        if cfg.positions == "sincos":
            x = x + jnp.asarray(sincos_positions(x.shape[1], cfg.width), x.dtype)
        for i in range(cfg.layers):
            x = Block(cfg.width, cfg.heads, dtype=dt, name=f"merge_{i}")(x)
        return layer_norm("norm", dt)(x)
