"""Feature preparation: a BEAT2-format root -> a feature cache for MTA-VAE and MMAG.

Command:   magjax prepare --data data/synthetic --out cache/synthetic --config configs/prepare.py[:variant]
           [--features hubert --hubert-model DIR] [--features clap --clap-model DIR] [--word-vectors cc.en.300.bin]
Hardware:  any CPU; HuBERT runs in Flax on whatever device JAX has.
Time:      the default synthetic corpus (12 min of audio) ~7 s on a 2-core CPU (motion, MFCC, onset and
           amplitude, word ids); HuBERT-base adds 0.08 s (torch) to 0.14 s (Flax) per second of audio there.
Result:    manifest.json, vocab.json, train/val/test folders with per-frame features and windows
           (64 frames, stride 20; test sequences whole).

Variants:
  default    every speaker of the root.
  scott      BEAT2 speaker 2 only, the protocol of EMAGE's and MAG's tables.
  tiny       tests and --quick demos: window 32, stride 16, 13 MFCCs.
Add ``face`` to store the face too (the jaw and the 100 expression coefficients: ``--features face``), which
``configs/mtavae_beat2.py:...,face`` trains.
"""

import dataclasses

import ml_collections

from magjax.core.config import OneOf, from_dataclass, parse_arg
from magjax.readers.configs import Beat2DataConfig, PrepareConfig

COMMAND = "prepare"
VARIANTS = ("default", "scott", "tiny", "tiny,face")


def get_config(arg=None):
    a = parse_arg(arg, data=OneOf("default", ("default", "scott")), tiny=False, face=False)
    data = Beat2DataConfig(root="data/beat2", speakers=(2,)) if a.data == "scott" else Beat2DataConfig()
    prep = PrepareConfig(window=32, stride=16, n_mfcc=13) if a.tiny else PrepareConfig()
    if a.face:
        prep = dataclasses.replace(prep, features=prep.features + ("face",))
    return ml_collections.ConfigDict({"data": from_dataclass(data).to_dict(), "prepare": from_dataclass(prep).to_dict()})
