"""magjax's own FGD evaluator: EMAGE's AESKConv_240_100 architecture trained on the cache at hand.

Command:   magjax train evaluator --config configs/fgd_evaluator.py[:tiny][,steps=N] --data CACHE --workdir W
Hardware:  full: one accelerator or a CPU (the network is small); tiny: any 2-core CPU.
Time:      tiny ~1 min on a 2-core CPU (300 steps); full (50 000 steps) about an hour on a GPU.
Result:    W/checkpoints, W/metrics.jsonl (reconstruction L1 falls); ``magjax evaluate --evaluator W`` uses it.

The architecture is always EMAGE's (330 -> 240 features per 16 frames), so features stay comparable;
``tiny`` only shortens training. For literature-comparable BEAT2 numbers use EMAGE's released weights
(``--evaluator AESKConv_240_100.bin``) instead.
"""

import ml_collections

from magjax.core.config import from_dataclass, parse_arg
from magjax.models.configs import FGDConfig
from magjax.train.configs import FGDLoss, OptimConfig, TrainConfig

COMMAND = "train evaluator"
VARIANTS = ("full", "tiny")


def get_config(arg=None):
    a = parse_arg(arg, full=False, tiny=False, steps=0)
    steps = a.steps or (300 if a.tiny else 50_000)
    train = TrainConfig(batch_size=16, steps=steps, log_every=25, eval_every=100, ckpt_every=100, eval_batches=2) if a.tiny \
        else TrainConfig(batch_size=64, steps=steps, log_every=100, eval_every=2000, ckpt_every=2000)
    optim = OptimConfig(lr=1e-3 if a.tiny else 3e-4, total_steps=steps, warmup_steps=10 if a.tiny else 1000,
                        ema_decay=0.95 if a.tiny else 0.999)
    return ml_collections.ConfigDict({
        "variant": arg or "",
        "model": from_dataclass(FGDConfig()).to_dict(),
        "loss": from_dataclass(FGDLoss()).to_dict(),
        "optim": from_dataclass(optim).to_dict(),
        "train": from_dataclass(train).to_dict(),
    })
