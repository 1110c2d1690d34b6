"""The built-in synthetic BEAT2-format corpus (not BEAT2; ``magjax/readers/synthetic.py`` says what it holds).

Command:   magjax make-data synthetic --config configs/synthetic.py[:tiny] --out data/synthetic
Hardware:  any CPU.
Time:      default ~2 s on a 2-core CPU (4 speakers x 3 min); tiny under 1 s.
Result:    smplxflame_30/, wave16k/, textgrid/, train_test_split.csv, speakers.json; default 24 clips
           of 30 s (per speaker 4 train, 1 val, 1 test), tiny 6 clips of 12 s.

Arg:       ``tiny`` (tests and --quick demos); ``speakers=N``, ``minutes=M``, ``seed=S``.
"""

from magjax.core.config import from_dataclass, parse_arg
from magjax.readers.configs import SyntheticConfig

COMMAND = "make-data synthetic"
VARIANTS = ("default", "tiny")


def get_config(arg=None):
    a = parse_arg(arg, default=False, tiny=False, speakers=0, minutes=0.0, seed=0)
    cfg = SyntheticConfig(speakers=2, minutes=0.6, clip_seconds=12.0) if a.tiny else SyntheticConfig()
    cfg = from_dataclass(cfg)
    for key in ("speakers", "minutes"):
        if a[key]:
            cfg[key] = a[key]
    cfg.seed = a.seed
    return cfg
