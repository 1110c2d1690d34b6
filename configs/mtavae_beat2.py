"""Stage 1, MTA-VAE and the rows of the paper's Table 3, on a feature cache (magjax prepare).

Command:   magjax train vae --config configs/mtavae_beat2.py[:row[,tiny][,steps=N][,bf16]] --data CACHE --workdir W
Hardware:  paper scale: one accelerator (the paper: one A800); tiny: any 2-core CPU.
Precision: on a GPU or TPU add ``bf16`` (train.compute_dtype=bfloat16: the products in bf16; params,
           optimiser state, normalisation statistics, softmax and losses float32). On a CPU keep float32
           (the default): XLA:CPU runs bf16 slower (BENCHMARKS.md).
Time:      tiny ~2 min on a 2-core CPU (1500 steps); paper scale (100 000 steps) hours on a GPU.
Result:    W/checkpoints (orbax), W/metrics.jsonl; the reconstruction loss falls by more than 2x, and
           ``magjax evaluate --checkpoint W`` reports Rec; tiny on the demo corpus: < 1 degree per joint.

Rows (Table 3):
  mta_vae  (default) VAE + contrastive alignment to audio and text embeddings (needs clap features)
  ma_vae   audio alignment only      mt_vae   text alignment only
  vae      no alignment (runs on a cache without CLAP features)
  vqvae    EMAGE's VQ-VAE baseline: codebook 256 x 256, beta 1, straight-through
Add ``tiny`` for the CPU size (width 64, 2 layers, latent 16, batch 16, 1500 steps: the tiny hands VAE
leaves a reconstruction plateau near step 1000) and ``steps=N`` to set the run's and the schedule's length.
Add ``causal`` for decoders with no look-ahead (``VAEConfig.causal_decoder``: what ``magjax stream --hop``
needs for its lowest latency).
Add ``face`` to train the face with the body: EMAGE's three parts and a fourth, the jaw and the 100 expression
coefficients (``parts=emage_face``; the cache needs ``magjax prepare --features face``); stage 2 then generates
all four (``configs/mag_beat2.py`` follows the stage-1 run's parts). The paper's rows stay body-only.
Add ``parts=two`` (body, hands), ``parts=four`` (torso, arms, hands, lower) or ``parts=emage_face`` (EMAGE's
three and the face: the jaw and 100 expression coefficients; the cache needs ``magjax prepare --features face``)
to split the body otherwise than EMAGE's upper, hands, lower (``magjax.core.parts``; stage 2, generation and hints follow the run's
parts). A split of your own: ``MTAVAEConfig.parts`` / ``extra_parts`` (``PartSpec``: name, joints, translation, contact)
and ``part_vae`` (a VAE config per part) in a config file of yours.
"""

import dataclasses

import ml_collections

from magjax.core.config import OneOf, from_dataclass, parse_arg
from magjax.core.errors import ConfigError
from magjax.core.parts import SPLITS
from magjax.models.configs import LossWeights, MTAVAEConfig, VAEConfig
from magjax.train.configs import OptimConfig, TrainConfig

COMMAND = "train vae"
ROWS = {
    "mta_vae": dict(align_audio=True, align_text=True),
    "ma_vae": dict(align_audio=True, align_text=False),
    "mt_vae": dict(align_audio=False, align_text=True),
    "vae": dict(align_audio=False, align_text=False),
    "vqvae": dict(align_audio=False, align_text=False),
}
VARIANTS = tuple(ROWS) + tuple(f"{row},tiny" for row in ROWS) + ("mta_vae,bf16", "vae,tiny,causal", "vae,tiny,parts=two",
                                                                  "vae,tiny,parts=four", "vae,tiny,parts=emage_face",
                                                                  "mta_vae,face") + tuple(f"{row},tiny,face" for row in ROWS)


def get_config(arg=None):
    a = parse_arg(arg, row=OneOf("mta_vae", tuple(ROWS)), tiny=False, steps=0, bf16=False, causal=False,
                  parts=OneOf("emage", tuple(SPLITS)), face=False)
    if a.face and a.parts not in ("emage", "emage_face"):
        raise ConfigError(f"configs/mtavae_beat2.py: face adds the face to EMAGE's parts; parts={a.parts} with face is not a split "
                          "(use face alone, or parts=emage_face)")
    split = "emage_face" if a.face else a.parts
    vae = VAEConfig(width=64, layers=2, latent_dim=16) if a.tiny else VAEConfig()
    vae = dataclasses.replace(vae, causal_decoder=a.causal)
    if a.row == "vqvae":
        vae = VAEConfig(width=vae.width, layers=vae.layers, quantize=True, variational=False, codebook_size=256, beta=1.0,
                        causal_decoder=a.causal)
    model = MTAVAEConfig(vae=vae, parts=SPLITS[split], **ROWS[a.row])
    steps = a.steps or (1500 if a.tiny else 100_000)
    train = TrainConfig(batch_size=16, steps=steps, log_every=25, eval_every=100, ckpt_every=100, eval_batches=2) if a.tiny \
        else TrainConfig(batch_size=64, steps=steps, log_every=100, eval_every=2000, ckpt_every=2000)
    train = dataclasses.replace(train, compute_dtype="bfloat16" if a.bf16 else "float32")
    optim = OptimConfig(lr=1e-3 if a.tiny else 3e-4, total_steps=steps, warmup_steps=10 if a.tiny else 1000,
                        ema_decay=0.95 if a.tiny else 0.999)
    return ml_collections.ConfigDict({
        "variant": arg or "",
        "model": from_dataclass(model).to_dict(),
        "loss": from_dataclass(LossWeights()).to_dict(),
        "optim": from_dataclass(optim).to_dict(),
        "train": from_dataclass(train).to_dict(),
    })
