"""Feature preparation: a BEAT2-format root -> a feature cache for MTA-VAE and MMAG.

Command:   magjax prepare --data data/synthetic --out cache/synthetic --config configs/prepare.py[:variant]
           [--features hubert --hubert-model DIR] [--features clap --clap-model DIR] [--word-vectors cc.en.300.bin]
Hardware:  CPU (HuBERT/CLAP use a GPU when torch sees one is not wired yet: CPU only).
Time:      default on the default synthetic corpus (12 min of audio): ~15 s on a 2-core CPU
           (motion + MFCC + onset/amplitude + word ids; see BENCHMARKS.md); HuBERT-base adds about
           0.2-0.3 s per second of audio on that CPU.
Result:    manifest.json, vocab.json, train/val/test folders with per-frame features and windows
           (64 frames, stride 20; test sequences whole).

Variants:
  default    every speaker of the root (BEAT2: pass --config.data.speakers=[2] for EMAGE's speaker 2).
  scott      BEAT2 speaker 2 only, the protocol of EMAGE's and MAG's tables.
  tiny       tests and --quick demos: window 32, stride 16, 13 MFCCs.
"""

import ml_collections

from magjax.config import from_dataclass
from magjax.data.beat2 import Beat2DataConfig
from magjax.data.prepare import PrepareConfig

VARIANTS = ("default", "scott", "tiny")


def get_config(arg=None):
    arg = arg or "default"
    if arg == "default":
        data, prep = Beat2DataConfig(), PrepareConfig()
    elif arg == "scott":
        data, prep = Beat2DataConfig(root="data/beat2", speakers=(2,)), PrepareConfig()
    elif arg == "tiny":
        data, prep = Beat2DataConfig(), PrepareConfig(window=32, stride=16, n_mfcc=13)
    else:
        raise ValueError(f"unknown variant {arg!r}; variants: {VARIANTS}")
    return ml_collections.ConfigDict({"data": from_dataclass(data).to_dict(), "prepare": from_dataclass(prep).to_dict()})
