"""Stage 2, MMAG: the fusion block, the masked autoregressive transformer and the diffusion head, over a
stage-1 checkpoint's latents (rows of the paper's Tables 1 and 4).

Command:   magjax train mmag --config configs/mag_beat2.py[:variant[,tiny]] --data CACHE --vae W_VAE --workdir W
Hardware:  paper scale: one accelerator; tiny: any 2-core CPU.
Time:      tiny ~1-2 min on a 2-core CPU (300 steps); paper scale hours on a GPU.
Result:    W/checkpoints, W/metrics.jsonl; the diffusion loss falls (tiny: clearly below its first value).

Variants:
  mag       (default) HGAT with MFCC + onset/amplitude, HuBERT (when the cache has it) and text
  no_hgat   "MAG (wo HGAT)": an MLP over the concatenated features instead of HGAT
  no_text   "MAG (w HGAT, wo Text)"
  no_hubert HGAT without the HuBERT branch (for caches without HuBERT features)
Add ",tiny" for the CPU size (width 64, 1+1 blocks, head 64 x 2, batch 16, 300 steps, lr 3e-3, local
token attention of +-4 frames: with full attention the tiny model memorised training windows instead of
reading its neighbours; BENCHMARKS.md "Does stage 2 listen"; lr 3e-3 rather than 1e-3: at 800 steps
diffusion loss 0.118 vs 0.154, generated tokens' frame-to-frame change 0.97 vs 1.31 (data 0.55), "Stage 2's jitter").

Every variant trains 30% of its windows without their words (``stage2.text_drop=0.3``; the paper does not
say): generation without a TextGrid or transcript feeds "no words", which a model trained with words
always present never saw. The tiny model at 10 000 steps without it: FGD x10 0.061 with words, 0.365
without; with it: 0.057 and 0.054, and its beats line up with the true audio better (BC gap over the
phrase-shuffled control on 32 held-out sequences +0.029 +- 0.008 vs +0.013 +- 0.008; BENCHMARKS.md, "The
shuffled-audio control").
"""

import ml_collections

from magjax.config import from_dataclass
from magjax.models.diffloss import DiffLossConfig
from magjax.models.fusion import FusionConfig
from magjax.models.mar import MMAGConfig
from magjax.train.loop import TrainConfig
from magjax.train.mmag_task import MMAGTrainConfig
from magjax.train.optim import OptimConfig

VARIANTS = ("mag", "no_hgat", "no_text", "no_hubert", "tiny", "mag,tiny", "no_hgat,tiny", "no_text,tiny", "no_hubert,tiny")


def get_config(arg=None):
    names = [a for a in (arg or "mag").split(",") if a]
    tiny = "tiny" in names
    rows = [n for n in names if n != "tiny"] or ["mag"]
    if len(rows) != 1 or rows[0] not in ("mag", "no_hgat", "no_text", "no_hubert"):
        raise ValueError(f"unknown variant {arg!r}; variants: {VARIANTS}")
    row = rows[0]
    width = 64 if tiny else 512
    fusion = FusionConfig(kind="mlp" if row == "no_hgat" else "hgat", width=width, text=row != "no_text",
                          heads=2 if tiny else 8, text_dim=16 if tiny else 300)
    head = DiffLossConfig(width=64 if tiny else 1024, depth=2 if tiny else 3, learn_sigma=False)
    steps = 300 if tiny else 200_000
    # token_dim, length, num_speakers and the fusion's input sizes are set from the stage-1 run and the cache
    model = MMAGConfig(width=width, enc_depth=1 if tiny else 6, dec_depth=1 if tiny else 6, heads=2 if tiny else 8,
                       buffer=4 if tiny else 8, fusion=fusion, diffloss=head, attn_window=4 if tiny else 0)
    train = TrainConfig(batch_size=16, steps=steps, log_every=25, eval_every=100, ckpt_every=100, eval_batches=2) if tiny \
        else TrainConfig(batch_size=120, steps=steps, log_every=100, eval_every=2000, ckpt_every=2000)
    optim = OptimConfig(lr=3e-3 if tiny else 2e-4, b1=0.9, b2=0.95, weight_decay=0.02, total_steps=steps,
                        warmup_steps=20 if tiny else 2000, schedule="constant" if not tiny else "cosine",
                        grad_clip=3.0, ema_decay=0.95 if tiny else 0.9999)
    return ml_collections.ConfigDict({
        "variant": ",".join(names),
        "use_hubert": row != "no_hubert" and not tiny,
        "model": from_dataclass(model).to_dict(),
        "stage2": from_dataclass(MMAGTrainConfig(text_drop=0.3)).to_dict(),
        "optim": from_dataclass(optim).to_dict(),
        "train": from_dataclass(train).to_dict(),
    })
