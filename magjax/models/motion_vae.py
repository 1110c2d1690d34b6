"""MTA-VAE: per-body-part TCN motion VAEs with a continuous per-frame latent (paper section 3.2).

Dimension legend: B batch, T frames, P part dims (upper 78, hands 180, lower 61), W TCN width (256),
Z latent channels (64), K codebook size, D contrastive embedding width.

The encoder is EMAGE's VQEncoderV5 (``vae_layer`` x [Conv1d k3 -> LeakyReLU(0.2) -> ResBlock], width W,
no temporal downsampling), followed by ``fc_mu``/``fc_logvar`` (EMAGE's VAEConv naming) to a diagonal
Gaussian of Z channels per frame. The decoder is EMAGE's VQDecoderV5 (2 ResBlocks, ``vae_layer`` x
[Conv1d k3 -> LeakyReLU], final Conv1d), with an input Conv1d Z -> W when Z != W. The VQ-VAE baseline is
EMAGE's VQVAEConvZero: no Gaussian head, the quantiser on the W-channel encoder output.

Parameter names map one-to-one onto the torch twin's state_dict (``magjax.torch_ref.motion_vae``):
``encoder.main.0.weight`` <-> ``params["encoder"]["main_0"]["kernel"]`` (Conv1d [out, in, k] <-> [k, in, out]).
"""

from __future__ import annotations

import math

import flax.linen as nn
import jax
import jax.numpy as jnp

from magjax.models.configs import MTAVAEConfig, VAEConfig


def _conv(features, name, stride=1, dtype=jnp.float32, causal=False):
    """Kernel-3 convolution (centred; ``causal``: the two frames before and none after) or, at stride 2, EMAGE's
    kernel-4 downsampling one."""
    if stride == 1:
        return nn.Conv(features, (3,), padding=((2, 0),) if causal else ((1, 1),), name=name, dtype=dtype,
                       kernel_init=nn.initializers.xavier_normal(), bias_init=nn.initializers.zeros)
    return nn.Conv(features, (4,), strides=(2,), padding=((1, 1),), name=name, dtype=dtype,
                   kernel_init=nn.initializers.xavier_normal(), bias_init=nn.initializers.zeros)


def _lrelu(x):
    return jax.nn.leaky_relu(x, 0.2)


def _masked(x, mask):
    """Zero the padded frames of x [B, T, C] (mask [B, T], 1 = a real frame; None: no padding). Applied to
    every convolution's input, so a sequence padded at its end gives, on its real frames, exactly what the
    unpadded sequence gives with the convolutions' own zero padding."""
    return x if mask is None else x * mask[..., None].astype(x.dtype)


class ResBlock(nn.Module):
    """x + Conv(LReLU(Conv(x))), kernel 3 (``causal``: see ``_conv``): [B, T, C] -> [B, T, C] (``mask`` [B, T]:
    see ``_masked``)."""

    channels: int
    dtype: jnp.dtype = jnp.float32
    causal: bool = False

    @nn.compact
    def __call__(self, x, mask=None):
        """``x`` [B, T, C], ``mask`` [B, T] bool (frames outside it zeroed before each conv) -> [B, T, C]."""
        h = _conv(self.channels, "model_0", dtype=self.dtype, causal=self.causal)(_masked(x, mask))
        return x + _conv(self.channels, "model_2", dtype=self.dtype, causal=self.causal)(_masked(_lrelu(h), mask))


class TCNEncoder(nn.Module):
    """EMAGE VQEncoderV5: [B, T, P] -> [B, T / stride, W]; ``mask`` [B, T] marks the real frames of a padded
    batch (T and every real length a multiple of the stride; ``_masked``)."""

    cfg: VAEConfig
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x, mask=None):
        """A part ``x`` [B, T, part_dim], ``mask`` [B, T] bool -> features [B, T / stride, width]."""
        idx = 0
        for i in range(self.cfg.layers):
            down = i < self.cfg.n_down
            x = _lrelu(_conv(self.cfg.width, f"main_{idx}", stride=2 if down else 1, dtype=self.dtype)(_masked(x, mask)))
            if down and mask is not None:
                mask = mask[:, ::2]
            x = ResBlock(self.cfg.width, self.dtype, name=f"main_{idx + 2}")(x, mask)
            idx += 3
        return x


class TCNDecoder(nn.Module):
    """EMAGE VQDecoderV5: [B, T / stride, Z] -> [B, T, P]; ``mask`` [B, T / stride] marks the real tokens of
    a padded batch (``_masked``). With ``cfg.causal_decoder`` every kernel-3 convolution reads the two tokens
    before and none after, so a frame depends on its own token and earlier ones only (no look-ahead)."""

    cfg: VAEConfig
    out_dim: int
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, z, mask=None):
        """Latents ``z`` [B, T / stride, code_dim], ``mask`` [B, T / stride] bool -> the part [B, T, part_dim]."""
        cfg, idx, dt, causal = self.cfg, 0, self.dtype, self.cfg.causal_decoder
        if cfg.code_dim != cfg.width:
            z = _conv(cfg.width, "main_0", dtype=dt, causal=causal)(_masked(z, mask))
            idx = 1
        for _ in range(2):
            z = ResBlock(cfg.width, dt, causal, name=f"main_{idx}")(z, mask)
            idx += 1
        for i in range(cfg.layers):
            if i < cfg.n_down:  # nearest-neighbour upsampling x2 (EMAGE VQDecoderV4; a slot of main)
                z = jnp.repeat(z, 2, axis=1)
                mask = None if mask is None else jnp.repeat(mask, 2, axis=1)
                idx += 1
            out = cfg.width if i < cfg.layers - 1 else self.out_dim
            z = _lrelu(_conv(out, f"main_{idx}", dtype=dt, causal=causal)(_masked(z, mask)))
            idx += 2
        return _conv(self.out_dim, f"main_{idx}", dtype=dt, causal=causal)(_masked(z, mask)).astype(jnp.float32)


class Quantizer(nn.Module):
    """EMAGE's quantiser: nearest code by squared L2, straight-through gradients.

    Returns (z_q [B, T, W], indices [B, T], loss, perplexity); loss = mean((z_q - sg z)^2) +
    beta * mean((sg z_q - z)^2).
    """

    codebook_size: int
    dim: int
    beta: float

    @nn.compact
    def __call__(self, z):
        """``z`` [B, T, D] -> ``quantize``'s outputs with the codebook ``embedding`` [codebook_size, D]."""
        k = self.codebook_size
        init = lambda key, shape, dtype=jnp.float32: jax.random.uniform(key, shape, dtype, -1.0 / k, 1.0 / k)  # EMAGE
        codebook = nn.Embed(k, self.dim, embedding_init=init, name="embedding").embedding  # torch: embedding.weight
        return quantize(z, codebook, self.beta)


def quantize(z, codebook, beta):
    """Nearest-code quantisation of ``z`` [B, T, D] by ``codebook`` [K, D] -> (straight-through codes [B, T, D], indices
    [B, T], VQ loss with commitment ``beta``, perplexity)."""
    flat = z.reshape(-1, z.shape[-1])
    d = jnp.sum(flat**2, 1, keepdims=True) + jnp.sum(codebook**2, 1) - 2 * flat @ codebook.T
    idx = jnp.argmin(d, axis=1)
    z_q = codebook[idx].reshape(z.shape)
    loss = jnp.mean((z_q - jax.lax.stop_gradient(z)) ** 2) + beta * jnp.mean((jax.lax.stop_gradient(z_q) - z) ** 2)
    z_st = z + jax.lax.stop_gradient(z_q - z)
    e_mean = jnp.mean(jax.nn.one_hot(idx, codebook.shape[0], dtype=z.dtype), axis=0)
    perplexity = jnp.exp(-jnp.sum(e_mean * jnp.log(e_mean + 1e-10)))
    return z_st, idx.reshape(z.shape[:-1]), loss, perplexity


class PartVAE(nn.Module):
    """One body part's autoencoder.

    ``__call__(x [B, T, P], noise [B, T', Z] | None)`` returns a dict with ``recon`` [B, T, P], ``mu`` and
    ``logvar`` [B, T', Z] (VAE), ``latent`` (what the decoder took), and for the VQ-VAE ``vq_loss``,
    ``perplexity``, ``indices``. ``noise`` is the reparameterisation draw (None: decode the mean).
    """

    cfg: VAEConfig
    part_dim: int
    dtype: jnp.dtype = jnp.float32  # the convolutions' compute dtype; heads, quantiser and outputs float32

    def setup(self):
        """Submodules under EMAGE's names: ``encoder``, ``fc_mu`` / ``fc_logvar`` (continuous) or ``quantizer`` (VQ),
        ``decoder``."""
        cfg = self.cfg
        self.encoder = TCNEncoder(cfg, self.dtype)
        if cfg.quantize:
            self.quantizer = Quantizer(cfg.codebook_size, cfg.width, cfg.beta)
        else:
            self.fc_mu = nn.Dense(cfg.latent_dim, kernel_init=nn.initializers.xavier_normal())
            if cfg.variational:
                self.fc_logvar = nn.Dense(cfg.latent_dim, kernel_init=nn.initializers.xavier_normal())
        self.decoder = TCNDecoder(cfg, self.part_dim, self.dtype)

    def encode(self, x, mask=None):
        """[B, T, P] -> (mu [B, T', Z], logvar [B, T', Z] or None); for the VQ-VAE mu is the quantised code.
        ``mask`` [B, T]: the real frames of a padded batch (outputs on padded frames are meaningless)."""
        h = self.encoder(x, mask).astype(jnp.float32)
        if self.cfg.quantize:
            return self.quantizer(h)[0], None
        return self.fc_mu(h), (self.fc_logvar(h) if self.cfg.variational else None)

    def decode(self, z, mask=None):
        """[B, T', Z] -> [B, T, P]; ``mask`` [B, T']: the real tokens of a padded batch."""
        return self.decoder(z, mask)

    def __call__(self, x, noise=None):
        """A part ``x`` [B, T, part_dim], ``noise`` [B, T', latent_dim] for the reparameterised sample (None: the mean)
        -> {``latent``, ``recon`` [B, T, part_dim], ``mu`` / ``logvar`` or the VQ terms}."""
        h = self.encoder(x).astype(jnp.float32)
        out = {}
        if self.cfg.quantize:
            z, idx, vq_loss, perplexity = self.quantizer(h)
            out.update(vq_loss=vq_loss, perplexity=perplexity, indices=idx)
        else:
            mu = self.fc_mu(h)
            out["mu"] = mu
            z = mu
            if self.cfg.variational:
                logvar = self.fc_logvar(h)
                out["logvar"] = logvar
                if noise is not None:
                    z = mu + jnp.exp(0.5 * logvar) * noise
        out["latent"] = z
        out["recon"] = self.decoder(z)
        return out


class AttentionPool(nn.Module):
    """CLAPSpeech-style attentive pooling: softmax over time of a per-frame score. [B, T, D] -> [B, D].

    The score has no bias: softmax is shift-invariant, so a bias would get an exactly-zero gradient (and
    Adam would turn its float-rounding gradient into updates that differ between frameworks)."""

    @nn.compact
    def __call__(self, h):
        """``h`` [B, T, D] -> [B, D], softmax-weighted over time by a learnt score (``score``)."""
        w = jax.nn.softmax(nn.Dense(1, use_bias=False, name="score")(h)[..., 0], axis=-1)
        return jnp.einsum("bt,btd->bd", w, h)


class ContrastiveHead(nn.Module):
    """Linear Z -> D per frame, then attention pooling: e_m [B, T, Z] -> z_m [B, D]."""

    dim: int

    @nn.compact
    def __call__(self, latent):
        """Latents [B, T', latent_dim] -> one embedding per window [B, embed_dim]."""
        return AttentionPool(name="pool")(nn.Dense(self.dim, name="proj")(latent))




class MTAVAE(nn.Module):
    """All parts: ``__call__(parts {name: [B, T, P]}, noise {name: [B, T', Z]} | None)`` -> per-part outputs.

    Each part output also holds ``z_m`` [B, D] (pooled contrastive embedding) when alignment is on; the
    model output has ``logit_scale`` (a scalar) then.
    """

    cfg: MTAVAEConfig
    dtype: jnp.dtype = jnp.float32  # compute dtype of the part VAEs' convolutions (``PartVAE``)

    def setup(self):
        """One ``PartVAE`` per part (``{part}_vae``), their alignment heads (``{part}_align``) and the temperature
        ``logit_scale``."""
        self.vaes = {p.name: PartVAE(self.cfg.vae_of(p.name), p.dim, self.dtype, name=f"{p.name}_vae") for p in self.cfg.specs}
        if self.cfg.aligned:
            self.heads = {p: ContrastiveHead(self.cfg.embed_dim, name=f"{p}_align") for p in self.cfg.parts}
            init = math.log(1.0 / self.cfg.temperature)
            if self.cfg.learn_temperature:  # CLIP: log(1 / 0.07), learnt
                self.logit_scale = self.param("logit_scale", lambda _: jnp.asarray(init, jnp.float32))
            else:
                self.logit_scale = jnp.asarray(init, jnp.float32)

    def __call__(self, parts, noise=None):
        """``parts`` {part: [B, T, part_dim]}, ``noise`` {part: [B, T', latent_dim]} or None -> {part: ``PartVAE``
        outputs (+ ``z_m`` [B, embed_dim] when aligned)}, with ``logit_scale``."""
        out = {}
        for p in self.cfg.parts:
            o = self.vaes[p](parts[p], None if noise is None else noise[p])
            if self.cfg.aligned:
                o["z_m"] = self.heads[p](o.get("mu", o["latent"]))
            out[p] = o
        if self.cfg.aligned:
            out["logit_scale"] = self.logit_scale
        return out

    def encode(self, parts, mask=None):
        """Latent means e_M: {name: [B, T, P]} -> [B, T', n_parts, Z] (the MMAG tokens); ``mask`` [B, T]
        marks the real frames of a padded batch."""
        return jnp.stack([self.vaes[p].encode(parts[p], mask)[0] for p in self.cfg.parts], axis=2)

    def decode(self, latents, mask=None):
        """[B, T', n_parts, Z] -> {name: [B, T, P]}; ``mask`` [B, T'] marks the real tokens of a padded batch."""
        return {p: self.vaes[p].decode(latents[:, :, i], mask) for i, p in enumerate(self.cfg.parts)}

    def reconstruct(self, parts, mask=None):
        """Encode-decode with the latent mean: {name: [B, T, P]} -> {name: [B, T, P]} (``mask`` [B, T])."""
        tmask = None if mask is None else mask[:, :: self.cfg.vae.stride]
        return self.decode(self.encode(parts, mask), tmask)
