"""Stage 2, MMAG: the fusion block, the masked autoregressive transformer and the diffusion head, over a
stage-1 run's latents (rows of the paper's Tables 1 and 4).

Command:   magjax train mmag --config configs/mag_beat2.py[:row[,tiny][,steps=N][,bf16]] --data CACHE --vae W_VAE --workdir W
Hardware:  paper scale: one accelerator; tiny: any 2-core CPU.
Precision: on a GPU or TPU add ``bf16`` (train.compute_dtype=bfloat16: the products in bf16; params,
           optimiser state, normalisation statistics, softmax and losses float32). On a CPU keep float32
           (the default): XLA:CPU runs bf16 slower (BENCHMARKS.md).
Time:      tiny ~1-2 min on a 2-core CPU (300 steps; the demo trains 800, ~4 min); paper scale
           (200 000 steps) hours on a GPU.
Result:    W/checkpoints, W/metrics.jsonl; the diffusion loss falls clearly below its first value, and
           ``magjax generate --checkpoint W`` makes motion that follows the audio (the demo's table).

Rows:
  mag       (default) HGAT with MFCC + onset/amplitude, HuBERT and text (the cache needs --features hubert;
            ``tiny`` leaves HuBERT out unless --config.use_hubert=True)
  no_hgat   "MAG (wo HGAT)": an MLP over the concatenated features instead of HGAT
  no_text   "MAG (w HGAT, wo Text)"
  no_hubert HGAT without the HuBERT branch (for caches without HuBERT features)
Add ``tiny`` for the CPU size (width 64, 1+1 blocks, head 64 x 2, batch 16, lr 3e-3, local token
attention of +-4 frames) and ``steps=N`` to set the run's and the schedule's length. Every row trains 30%
of its windows without their words (``stage2.text_drop``), so generation without a transcript is an input
the model has seen (docs/stage2_conditioning.md says why each tiny setting is what it is). Add
``part_hints`` to train the transformer on partly given tokens as well (``MMAGConfig.part_hints``: gesture
hints that keep some parts; without it they are kept by the training-free write-back), and ``spans`` to
hide one contiguous stretch in half of the windows (``MMAGTrainConfig.span_prob``: windows mostly known, as a
short-hop live stream and in-filling give the model). Add ``face`` over a stage-1 run with the face
(``configs/mtavae_beat2.py:...,face``): stage 2 always generates the stage-1 run's parts, and ``face`` widens the
tiny diffusion head to 128 for the four parts' 64 channels (a head no wider than its token does not learn to
denoise it; the paper size's 1024 needs nothing). Add ``flow`` to train the per-token head with flow matching
instead of MAR's DDPM (``DiffLossConfig.process``: the velocity of the straight path between token and noise,
``magjax.models.flow``); it samples in a few Euler or Heun steps (``--method euler|heun --steps N``). Add
``meanflow`` for MeanFlow's head (the average velocity over an interval; one or two steps, ``--steps 1``).
"""

import dataclasses

import ml_collections

from magjax.core.config import OneOf, from_dataclass, parse_arg
from magjax.core.errors import ConfigError
from magjax.models.configs import DiffLossConfig, FusionConfig, MMAGConfig
from magjax.train.configs import MMAGTrainConfig, OptimConfig, TrainConfig

COMMAND = "train mmag"
ROWS = ("mag", "no_hgat", "no_text", "no_hubert")
VARIANTS = ROWS + tuple(f"{row},tiny" for row in ROWS) + ("mag,bf16", "mag,tiny,part_hints", "mag,tiny,spans", "mag,face",
                                                           "mag,tiny,face", "mag,flow", "mag,tiny,flow",
                                                           "mag,meanflow", "mag,tiny,meanflow")


def get_config(arg=None):
    a = parse_arg(arg, row=OneOf("mag", ROWS), tiny=False, steps=0, bf16=False, part_hints=False, spans=False, face=False,
                  flow=False, meanflow=False)
    if a.flow and a.meanflow:
        raise ConfigError("configs/mag_beat2.py: flow and meanflow are two heads; choose one")
    tiny, row = a.tiny, a.row
    width = 64 if tiny else 512
    fusion = FusionConfig(kind="mlp" if row == "no_hgat" else "hgat", width=width, text=row != "no_text",
                          heads=2 if tiny else 8, text_dim=16 if tiny else 300)
    head = DiffLossConfig(width=(128 if a.face else 64) if tiny else 1024, depth=2 if tiny else 3, learn_sigma=False,
                          process="flow" if a.flow else "meanflow" if a.meanflow else "ddpm")
    steps = a.steps or (300 if tiny else 200_000)
    # token_dim, length, num_speakers and the fusion's input sizes are set from the stage-1 run and the cache
    model = MMAGConfig(width=width, enc_depth=1 if tiny else 6, dec_depth=1 if tiny else 6, heads=2 if tiny else 8,
                       buffer=4 if tiny else 8, fusion=fusion, diffloss=head, attn_window=4 if tiny else 0,
                       part_hints=a.part_hints)
    train = TrainConfig(batch_size=16, steps=steps, log_every=25, eval_every=100, ckpt_every=100, eval_batches=2) if tiny \
        else TrainConfig(batch_size=120, steps=steps, log_every=100, eval_every=2000, ckpt_every=2000)
    train = dataclasses.replace(train, compute_dtype="bfloat16" if a.bf16 else "float32")
    optim = OptimConfig(lr=3e-3 if tiny else 2e-4, b1=0.9, b2=0.95, weight_decay=0.02, total_steps=steps,
                        warmup_steps=20 if tiny else 2000, schedule="cosine" if tiny else "constant",
                        grad_clip=3.0, ema_decay=0.95 if tiny else 0.9999)
    return ml_collections.ConfigDict({
        "variant": arg or "",
        "use_hubert": row != "no_hubert" and not tiny,
        "model": from_dataclass(model).to_dict(),
        "stage2": from_dataclass(MMAGTrainConfig(text_drop=0.3, span_prob=0.5 if a.spans else 0.0)).to_dict(),
        "optim": from_dataclass(optim).to_dict(),
        "train": from_dataclass(train).to_dict(),
    })
