"""Reading BEAT2-format data (BEAT2 itself, the synthetic corpus, or converted SHOW data).

Command:   magjax info --config configs/beat2.py[:variant] [--config.root=PATH]
Hardware:  any CPU.
Time:      reads every sequence once: ~1 s for the synthetic corpus, minutes for full BEAT2.
Result:    a per-split, per-speaker table of sequences, minutes and word counts.

Variants:
  scott      (default) BEAT2 speaker 2 only, as in EMAGE's and MAG's tables; root data/beat2.
  all        all 25 BEAT2 English speakers; root data/beat2.
  synthetic  every speaker of the built-in synthetic corpus; root data/synthetic.
  show       converted SHOW (TalkSHOW) data; root data/show (see magjax make-data show).
"""

from magjax.config import from_dataclass
from magjax.data.beat2 import Beat2DataConfig

VARIANTS = ("scott", "all", "synthetic", "show")


def get_config(arg=None):
    arg = arg or "scott"
    if arg == "scott":
        cfg = Beat2DataConfig(root="data/beat2", speakers=(2,))
    elif arg == "all":
        cfg = Beat2DataConfig(root="data/beat2")
    elif arg == "synthetic":
        cfg = Beat2DataConfig(root="data/synthetic")
    elif arg == "show":
        cfg = Beat2DataConfig(root="data/show")
    else:
        raise ValueError(f"unknown variant {arg!r}; variants: {VARIANTS}")
    return from_dataclass(cfg)
