"""The built-in synthetic BEAT2-format corpus (not BEAT2; see magjax/data/synthetic.py).

Command:   magjax make-data synthetic --config configs/synthetic.py[:tiny] --out data/synthetic
Hardware:  any CPU (measured on a 2-core x86_64 machine).
Time:      default ~2 s (4 speakers x 3 min); tiny well under 1 s.
Result:    smplxflame_30/, wave16k/, textgrid/, train_test_split.csv, speakers.json; default 24 clips
           of 30 s (per speaker 4 train, 1 val, 1 test), tiny 6 clips of 12 s.

Variants:  default, tiny (tests and --quick demos).
"""

from magjax.config import from_dataclass
from magjax.data.synthetic import SyntheticConfig

VARIANTS = ("default", "tiny")


def get_config(arg=None):
    arg = arg or "default"
    if arg == "tiny":
        return from_dataclass(SyntheticConfig(speakers=2, minutes=0.6, clip_seconds=12.0))
    if arg == "default":
        return from_dataclass(SyntheticConfig())
    raise ValueError(f"unknown variant {arg!r}; variants: {VARIANTS}")
