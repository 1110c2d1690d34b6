"""MTA-VAE losses (paper eq. 2-4), shared by training, evaluation and the parity tests.

Dimension legend: B batch, T frames, J joints of a part, P part dims, Z latent channels, D embedding width.

* rotation terms on the rotation matrices recovered from rot6d (Gram-Schmidt): ``rec`` = mean geodesic
  angle (rad), ``vel`` / ``acc`` = L1 of first / second temporal differences of the matrices (EMAGE);
* the part holding the root translation and foot contact (EMAGE's lower): ``trans`` = L1 on translation,
  ``trans_vel`` = L1 on its frame differences, ``contact`` = MSE on the 4 foot-contact channels (EMAGE's
  lower trainer); the part holding expression coefficients (the face): ``expressions`` = MSE on them,
  ``expressions_vel`` / ``expressions_acc`` = L1 of their first / second frame differences (EMAGE's face trainer);
* ``kl`` = KL(N(mu, exp(logvar)) || N(0, I)), summed over Z, averaged over B and T;
* ``vq`` = EMAGE's quantiser loss (VQ-VAE baseline);
* contrastive: InfoNCE in both directions between the pooled motion embedding z_m and the frozen
  audio (m2a, a2m) and text (m2t, t2m) embeddings, on L2-normalised vectors scaled by exp(logit_scale).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from magjax.body.geometry import geodesic_distance, matrix_to_rot6d, rot6d_to_matrix
from magjax.core.parts import PartSpec
from magjax.models.configs import LossWeights


def _matrices(x):
    return rot6d_to_matrix(x.reshape(*x.shape[:-1], x.shape[-1] // 6, 6))


def rotation_terms(gt, pred):
    """gt, pred: [B, T, J * 6] rot6d -> {rec, vel, acc} scalars."""
    rg, rp = _matrices(gt), _matrices(pred)
    dg, dp = jnp.diff(rg, axis=1), jnp.diff(rp, axis=1)
    return {
        "rec": jnp.mean(geodesic_distance(rp, rg)),
        "vel": jnp.mean(jnp.abs(dp - dg)),
        "acc": jnp.mean(jnp.abs(jnp.diff(dp, axis=1) - jnp.diff(dg, axis=1))),
    }


def root_terms(gt, pred, part: PartSpec):
    """The translation, contact and expression terms of a part holding them: gt, pred [B, T, P] (its rot6d, then
    3 translation, 4 contact and N expression channels, as ``part`` holds them) -> {trans, trans_vel},
    {contact} and / or {expressions, expressions_vel, expressions_acc} (EMAGE's face trainer: the coefficients' MSE
    and the L1 of their first and second frame differences)."""
    k, out = part.rot_dim, {}
    if part.translation:
        tg, tp = gt[..., k:k + 3], pred[..., k:k + 3]
        out["trans"] = jnp.mean(jnp.abs(tp - tg))
        out["trans_vel"] = jnp.mean(jnp.abs(jnp.diff(tp, axis=1) - jnp.diff(tg, axis=1)))
        k += 3
    if part.contact:
        out["contact"] = jnp.mean((pred[..., k:k + 4] - gt[..., k:k + 4]) ** 2)
        k += 4
    if part.expressions:
        eg, ep = gt[..., k:], pred[..., k:]
        dg, dp = jnp.diff(eg, axis=1), jnp.diff(ep, axis=1)
        out["expressions"] = jnp.mean((ep - eg) ** 2)
        out["expressions_vel"] = jnp.mean(jnp.abs(dp - dg))
        out["expressions_acc"] = jnp.mean(jnp.abs(jnp.diff(dp, axis=1) - jnp.diff(dg, axis=1)))
    return out


def kl_divergence(mu, logvar):
    """KL to N(0, I): sum over Z, mean over the rest."""
    return jnp.mean(jnp.sum(0.5 * (mu**2 + jnp.exp(logvar) - 1.0 - logvar), axis=-1))


def info_nce(z_m, z_x, logit_scale):
    """(motion->x, x->motion) cross-entropies, each averaged over the batch; positives on the diagonal."""
    z_m = z_m / jnp.linalg.norm(z_m, axis=-1, keepdims=True).clip(1e-8)
    z_x = z_x / jnp.linalg.norm(z_x, axis=-1, keepdims=True).clip(1e-8)
    logits = jnp.exp(logit_scale) * z_m @ z_x.T
    # the positives are the diagonal: each row's cross-entropy is -log_softmax at its own index
    m2x = -jnp.mean(jnp.diagonal(jax.nn.log_softmax(logits, axis=-1)))
    x2m = -jnp.mean(jnp.diagonal(jax.nn.log_softmax(logits.T, axis=-1)))
    return m2x, x2m


def mtavae_loss(outputs, batch, *, parts, weights: LossWeights, align_audio: bool, align_text: bool):
    """Total loss and named terms (``<part>/<term>``, ``total``).

    Args:
      outputs: ``MTAVAE.apply`` output.
      batch: ``{part: [B, T, P], "clap_audio": [B, D], "clap_text": [B, D]}`` (embeddings when aligned).
      parts: the parts' ``PartSpec`` (``MTAVAEConfig.specs``).
    """
    w = weights
    metrics, total = {}, 0.0
    for spec in parts:
        p = spec.name
        gt, o = batch[p], outputs[p]
        pred = o["recon"]
        k = spec.rot_dim
        terms = rotation_terms(gt[..., :k], pred[..., :k])
        terms.update(root_terms(gt, pred, spec))
        if "logvar" in o:
            terms["kl"] = kl_divergence(o["mu"], o["logvar"])
        if "vq_loss" in o:
            terms["vq"] = o["vq_loss"]
            metrics[f"{p}/perplexity"] = o["perplexity"]
        if align_audio:
            terms["m2a"], terms["a2m"] = info_nce(o["z_m"], batch["clap_audio"], outputs["logit_scale"])
        if align_text:
            terms["m2t"], terms["t2m"] = info_nce(o["z_m"], batch["clap_text"], outputs["logit_scale"])
        for name, value in terms.items():
            weight = w.contrastive if name in ("m2a", "a2m", "m2t", "t2m") else getattr(w, name)
            total = total + weight * value
            metrics[f"{p}/{name}"] = value
    metrics["total"] = total
    return total, metrics


def reconstruction_per_frame(gt, pred, part: PartSpec):
    """Per-frame evaluation numbers of one part's rotations, gt/pred [..., T, P] -> {name: [..., T]}:
    ``geodesic`` the mean geodesic angle over the part's joints (radians), ``rec_mse`` the mean squared error
    between the ground-truth rot6d and the *orthonormalised* predicted rot6d (the decoder's raw 6D output
    has a free scale)."""

    k = part.rot_dim
    rp = _matrices(pred[..., :k])
    angle = geodesic_distance(rp, _matrices(gt[..., :k]))
    d6 = matrix_to_rot6d(rp).reshape(*pred.shape[:-1], k)
    return {"geodesic": jnp.mean(angle.reshape(*pred.shape[:-1], -1), axis=-1), "rec_mse": jnp.mean((d6 - gt[..., :k]) ** 2, axis=-1)}

