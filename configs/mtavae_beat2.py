"""Stage 1, MTA-VAE and the rows of the paper's Table 3, on a feature cache (magjax prepare).

Command:   magjax train vae --config configs/mtavae_beat2.py[:variant[,tiny]] --data CACHE --workdir W
Hardware:  paper scale: one accelerator (the paper: one A800); tiny: any 2-core CPU.
Time:      tiny ~2 min on a 2-core CPU (1500 steps); paper scale hours on a GPU (see BENCHMARKS.md).
Result:    W/checkpoints (orbax), W/metrics.jsonl; reconstruction loss falls (tiny: by > 2x).

Variants (Table 3):
  mta_vae  (default) VAE + contrastive alignment to audio and text embeddings (needs clap features)
  ma_vae   audio alignment only      mt_vae   text alignment only
  vae      no alignment (runs on a cache without CLAP features)
  vqvae    EMAGE's VQ-VAE baseline: codebook 256 x 256, beta 1, straight-through
Add ",tiny" for the CPU size (width 64, 2 layers, latent 16, batch 16, 1500 steps), e.g. vae,tiny. The tiny
hands VAE sits on a plateau (geodesic rec ~0.05 rad) until about step 1000 and then drops to ~0.007; at 300
steps (the value until session 7) its reconstructions kept half the data's L1 diversity (3.7 vs 6.9) and FGD
x10 0.071, above random real windows, which capped stage 2 (BENCHMARKS.md, "Stage 1 was the ceiling").
"""

import ml_collections

from magjax.config import from_dataclass
from magjax.models.motion_vae import MTAVAEConfig, VAEConfig
from magjax.models.vae_losses import LossWeights
from magjax.train.loop import TrainConfig
from magjax.train.optim import OptimConfig

VARIANTS = ("mta_vae", "ma_vae", "mt_vae", "vae", "vqvae", "tiny", "mta_vae,tiny", "ma_vae,tiny", "mt_vae,tiny",
            "vae,tiny", "vqvae,tiny")
_ROWS = {
    "mta_vae": dict(align_audio=True, align_text=True),
    "ma_vae": dict(align_audio=True, align_text=False),
    "mt_vae": dict(align_audio=False, align_text=True),
    "vae": dict(align_audio=False, align_text=False),
    "vqvae": dict(align_audio=False, align_text=False),
}


def get_config(arg=None):
    names = [a for a in (arg or "mta_vae").split(",") if a]
    tiny = "tiny" in names
    rows = [n for n in names if n != "tiny"] or ["mta_vae"]
    if len(rows) != 1 or rows[0] not in _ROWS:
        raise ValueError(f"unknown variant {arg!r}; variants: {VARIANTS}")
    row = rows[0]
    vae = VAEConfig(width=64, layers=2, latent_dim=16) if tiny else VAEConfig()
    if row == "vqvae":
        vae = VAEConfig(width=vae.width, layers=vae.layers, quantize=True, variational=False, codebook_size=256, beta=1.0)
    model = MTAVAEConfig(vae=vae, **_ROWS[row])
    steps = 1500 if tiny else 100_000
    train = TrainConfig(batch_size=16, steps=steps, log_every=25, eval_every=100, ckpt_every=100, eval_batches=2) if tiny \
        else TrainConfig(batch_size=64, steps=steps, log_every=100, eval_every=2000, ckpt_every=2000)
    optim = OptimConfig(lr=1e-3 if tiny else 3e-4, total_steps=steps, warmup_steps=10 if tiny else 1000,
                        ema_decay=0.95 if tiny else 0.999)
    return ml_collections.ConfigDict({
        "variant": ",".join(names),
        "model": from_dataclass(model).to_dict(),
        "loss": from_dataclass(LossWeights()).to_dict(),
        "optim": from_dataclass(optim).to_dict(),
        "train": from_dataclass(train).to_dict(),
    })
