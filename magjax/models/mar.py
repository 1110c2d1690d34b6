"""MMAG: MAR's masked autoregressive encoder-decoder over per-frame continuous motion latents.

Dimension legend: B batch, L tokens (one per frame of a window), C token channels (3 parts x Z = 192),
D width, Nb buffer tokens, Zc condition width of the diffusion head (= D).

MAR's design with static shapes: the encoder sees the buffer (the speaker embedding in every slot) and
the visible tokens, masked tokens are hidden from it by an attention mask instead of being dropped;
the decoder gets the encoder output with a learned mask token at hidden positions. The fusion
conditioning (HGAT, time-aligned) is added to both the encoder and the decoder inputs. Condition
dropout (for classifier-free guidance) swaps the speaker for a learned null embedding and zeroes the
fusion conditioning of the dropped rows. The output ``z`` [B, L, D] conditions the diffusion head.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import flax.linen as nn
import jax.numpy as jnp

from magjax.models.configs import FusionConfig, MMAGConfig
from magjax.models.diffloss import SimpleMLPAdaLN
from magjax.models.fusion import Fusion
from magjax.models.layers import Block, key_mask, layer_norm, sincos_positions, window_mask, window_mask_at

_normal = nn.initializers.normal(0.02)
_xavier = nn.initializers.xavier_uniform()




def _pos_init(kind: str, offset: int = 0):
    if kind == "normal":
        return _normal
    return lambda key, shape, dtype=jnp.float32: jnp.asarray(sincos_positions(shape[1], shape[2], offset), dtype)


class MMAG(nn.Module):
    """``cfg`` sizes the model; ``make_fusion(cfg.fusion)`` builds the audio-text block (default HGAT,
    ``Fusion``): any Linen module mapping ``(low [B, L, Fl], hubert [B, L, Fh] | None, word_ids [B, L] |
    None) -> [B, L, Df]`` fits, its params living under ``fusion``."""

    cfg: MMAGConfig
    make_fusion: Callable[[FusionConfig], nn.Module] = Fusion
    dtype: jnp.dtype = jnp.float32  # compute dtype: params float32, products in ``dtype`` (magjax.models.layers)

    def setup(self):
        """Submodules under MAR's names (``z_proj``, ``cond_enc`` / ``cond_dec``, ``speaker_embed``, ``fake_latent``,
        ``mask_token``, the learnt position embeddings, ``encoder_blocks_{i}``, ``decoder_blocks_{i}``, ``head``) and
        the fusion block."""
        cfg, dt = self.cfg, self.dtype
        fusion = self.make_fusion(cfg.fusion)
        self.fusion = fusion.clone(dtype=dt) if hasattr(fusion, "dtype") else fusion
        self.z_proj = nn.Dense(cfg.width, kernel_init=_xavier, dtype=dt)
        self.cond_enc = nn.Dense(cfg.width, kernel_init=_xavier, dtype=dt)
        self.cond_dec = nn.Dense(cfg.width, kernel_init=_xavier, dtype=dt)
        self.speaker_embed = nn.Embed(cfg.num_speakers, cfg.width, embedding_init=_normal, dtype=dt)
        self.fake_latent = self.param("fake_latent", _normal, (1, cfg.width))
        self.mask_token = self.param("mask_token", _normal, (1, 1, cfg.width))
        n = cfg.length + cfg.buffer
        self.enc_pos = self.param("encoder_pos_embed_learned", _pos_init(cfg.pos_init), (1, n, cfg.width))
        self.dec_pos = self.param("decoder_pos_embed_learned", _pos_init(cfg.pos_init), (1, n, cfg.width))
        self.diff_pos = self.param("diffusion_pos_embed_learned", _pos_init(cfg.pos_init, cfg.buffer), (1, cfg.length, cfg.width))
        self.z_proj_ln = layer_norm(dtype=dt)
        self.encoder_blocks = [Block(cfg.width, cfg.heads, dtype=dt) for _ in range(cfg.enc_depth)]
        self.encoder_norm = layer_norm(dtype=dt)
        self.decoder_embed = nn.Dense(cfg.width, kernel_init=_xavier, dtype=dt)
        self.decoder_blocks = [Block(cfg.width, cfg.heads, dtype=dt) for _ in range(cfg.dec_depth)]
        self.decoder_norm = layer_norm(dtype=dt)
        self.head = SimpleMLPAdaLN(dataclasses.replace(cfg.diffloss, token_dim=cfg.token_dim, cond_dim=cfg.width), dtype=dt)
        if cfg.part_hints:
            self.part_embed = nn.Dense(cfg.width, use_bias=False, kernel_init=_normal, dtype=dt)

    def condition(self, low, hubert, word_ids):
        """Fusion features [B, L, D] (computed once per window; reused across sampling iterations)."""
        return self.fusion(low, hubert, word_ids)

    def __call__(self, tokens, mask, cond, speaker, drop, encode=None, given=None):
        """tokens [B, L, C], mask [B, L] bool (True = hidden), cond [B, L, Df] from ``condition``,
        speaker [B] int, drop [B] bool (condition dropout) -> z [B, L, D].

        ``given`` [B, L, P] bool (``cfg.part_hints`` models; P parts of C / P channels each): parts of hidden
        tokens that are given. A hidden token with a part given enters the encoder with those parts'
        channels of ``tokens`` and ``part_embed`` of the flags (it is still predicted: its z is read).

        ``encode`` [B, V] int (distinct positions, every visible one among them; None = all L): the encoder
        runs over the buffer and these V positions only, as MAR's drops the masked tokens; the hidden ones
        among them stay masked keys. The same z as over all L (a masked key has weight exactly 0), at
        V / L of the encoder's work: the sampler passes the positions a round can see."""
        cfg, dt = self.cfg, self.dtype
        b = tokens.shape[0]
        keep = (~drop).astype(dt)[:, None, None]
        spk = jnp.where(drop[:, None], self.fake_latent.astype(dt), self.speaker_embed(speaker))
        buf = jnp.broadcast_to(spk[:, None, :], (b, cfg.buffer, cfg.width))
        if cfg.part_hints:
            given = jnp.zeros(mask.shape + (cfg.n_parts,), bool) if given is None else given & mask[..., None]
            partial = jnp.any(given, axis=-1)
            channels = jnp.repeat(given, cfg.token_dim // given.shape[-1], axis=-1)
            tokens = jnp.where(mask[..., None] & ~channels, 0.0, tokens)  # a hidden token: its given parts only
            x = self.z_proj(tokens) + self.part_embed(given.astype(dt)) + keep * self.cond_enc(cond)
            mask = mask & ~partial  # the encoder sees partly given tokens; the decoder reads their encoding
        else:
            x = self.z_proj(tokens) + keep * self.cond_enc(cond)
        x = jnp.where(mask[..., None], 0.0, x)
        pos = self.enc_pos.astype(dt)
        local_all = window_mask(cfg.buffer, cfg.length, cfg.attn_window) if cfg.attn_window > 0 else None
        if encode is None:
            x = self.z_proj_ln(jnp.concatenate([buf, x], axis=1) + pos)
            valid = jnp.concatenate([jnp.ones((b, cfg.buffer), bool), ~mask], axis=1)
            local = local_all
        else:
            seen = jnp.take_along_axis(x, encode[..., None], axis=1) + jnp.take(pos[0, cfg.buffer:], encode, axis=0)
            x = self.z_proj_ln(jnp.concatenate([buf + pos[:, :cfg.buffer], seen], axis=1))
            valid = jnp.concatenate([jnp.ones((b, cfg.buffer), bool), ~jnp.take_along_axis(mask, encode, axis=1)], axis=1)
            at = jnp.concatenate([jnp.broadcast_to(jnp.arange(cfg.buffer), (b, cfg.buffer)), cfg.buffer + encode], axis=1)
            local = window_mask_at(at, cfg.buffer, cfg.attn_window) if cfg.attn_window > 0 else None
        attn = key_mask(valid)
        if local is not None:
            attn = attn & local
        for blk in self.encoder_blocks:
            x = blk(x, attn)
        x = self.decoder_embed(self.encoder_norm(x))
        if encode is not None:  # back to every position; the ones not encoded are hidden and get the mask token
            full = jnp.zeros((b, cfg.buffer + cfg.length, x.shape[-1]), x.dtype).at[:, :cfg.buffer].set(x[:, :cfg.buffer])
            x = full.at[jnp.arange(b)[:, None], cfg.buffer + encode].set(x[:, cfg.buffer:])
        hidden = jnp.concatenate([jnp.zeros((b, cfg.buffer), bool), mask], axis=1)
        x = jnp.where(hidden[..., None], self.mask_token.astype(x.dtype), x)
        x = x.at[:, cfg.buffer:].add(keep * self.cond_dec(cond))
        x = x + self.dec_pos.astype(dt)
        for blk in self.decoder_blocks:
            x = blk(x, local_all)
        return self.decoder_norm(x)[:, cfg.buffer:] + self.diff_pos.astype(dt)

    def denoise(self, x, t, z, interval=None):
        """The diffusion head: x [N, C], t [N] (network timesteps), z [N, D] -> [N, C or 2C]; ``interval`` [N]: a
        MeanFlow head's interval."""
        return self.head(x, t, z, interval)

    def init_all(self, tokens, mask, low, hubert, word_ids, speaker, drop):
        """Touches every submodule (for ``init``)."""
        given = jnp.zeros(mask.shape + (self.cfg.n_parts,), bool) if self.cfg.part_hints else None
        z = self(tokens, mask, self.condition(low, hubert, word_ids), speaker, drop, given=given)
        n = tokens.shape[0] * tokens.shape[1]
        return self.denoise(tokens.reshape(n, -1), jnp.zeros((n,), jnp.int32), z.reshape(n, -1))


def init_params(model: MMAG, key, batch: int = 1) -> dict:
    """``model``'s params drawn from ``key`` (``init_all`` on zero inputs [batch, L, ...]: the params depend on
    the key and ``model.cfg`` only); ``jax.eval_shape`` of it gives the shapes a checkpoint restores into."""
    cfg = model.cfg
    b, l, f = batch, cfg.length, cfg.fusion
    hubert = jnp.zeros((b, l, f.hubert_dim)) if f.hubert_dim else None
    words = jnp.zeros((b, l), jnp.int32) if f.text else None
    return model.init(key, jnp.zeros((b, l, cfg.token_dim)), jnp.zeros((b, l), bool), jnp.zeros((b, l, f.low_dim)), hubert,
                      words, jnp.zeros((b,), jnp.int32), jnp.zeros((b,), bool), method=MMAG.init_all)["params"]
