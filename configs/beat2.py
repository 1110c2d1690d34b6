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

from magjax.core.config import OneOf, from_dataclass, parse_arg
from magjax.readers.configs import Beat2DataConfig

COMMAND = "info"
VARIANTS = ("scott", "all", "synthetic", "show")
ROOTS = {"scott": "data/beat2", "all": "data/beat2", "synthetic": "data/synthetic", "show": "data/show"}


def get_config(arg=None):
    a = parse_arg(arg, data=OneOf("scott", VARIANTS))
    return from_dataclass(Beat2DataConfig(root=ROOTS[a.data], speakers=(2,) if a.data == "scott" else ()))
