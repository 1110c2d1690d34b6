"""A small MTA-VAE task shared by the training tests and the distributed worker."""

from magjax.models.configs import LossWeights, MTAVAEConfig, VAEConfig
from magjax.train.configs import OptimConfig, TrainConfig
from magjax.train.vae_task import MTAVAETask


def small_task(steps=4, parts=("lower",), **model):
    """One part (lower, which has every extra term) keeps compile time down; all three train in the stage-2
    fixture."""
    cfg = MTAVAEConfig(vae=VAEConfig(width=32, layers=2, latent_dim=8), parts=parts, align_audio=False,
                       align_text=False, **model)
    tcfg = TrainConfig(batch_size=8, steps=steps, seed=0, log_every=1, eval_every=0, ckpt_every=2, keep=5)
    return MTAVAETask(cfg, LossWeights()), OptimConfig(lr=1e-3, total_steps=20, warmup_steps=2), tcfg
