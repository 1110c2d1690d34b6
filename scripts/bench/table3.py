"""``table3``: the rows of the paper's Table 3 (VQ-VAE, VAE, MT-, MA-, MTA-VAE) trained at tiny size for the
same number of steps on the synthetic corpus; reconstruction on its test split."""

from __future__ import annotations

import os
import tempfile
import time


def bench_table3(quick: bool) -> list[dict]:
    from magjax.core.config import load_config, to_dataclass
    from magjax.data.cache import FeatureCache
    from magjax.data.prepare import prepare
    from magjax.models.configs import LossWeights, MTAVAEConfig
    from magjax.readers.configs import Beat2DataConfig, PrepareConfig, SyntheticConfig
    from magjax.readers.synthetic import make_synthetic_corpus
    from magjax.testing.random_models import make_random_clap
    from magjax.train.configs import OptimConfig, TrainConfig
    from magjax.train.loop import train
    from magjax.train.vae_task import MTAVAETask
    from magjax.trained.reconstruction import reconstruction_report

    rows = []
    steps = 20 if quick else 600
    with tempfile.TemporaryDirectory() as tmp:
        cfg = SyntheticConfig(speakers=2, minutes=0.6, clip_seconds=12.0) if quick else SyntheticConfig()
        make_synthetic_corpus(os.path.join(tmp, "corpus"), cfg)
        clap = make_random_clap(os.path.join(tmp, "clap"), ["synthetic corpus words"] * 20)
        prepare(Beat2DataConfig(root=os.path.join(tmp, "corpus")),
                PrepareConfig(features=("motion", "clap"), clap_model=str(clap), window=32 if quick else 64,
                              stride=16 if quick else 20), os.path.join(tmp, "cache"), progress=False)
        cache = FeatureCache(os.path.join(tmp, "cache"))
        for row in ("vqvae", "vae", "mt_vae", "ma_vae", "mta_vae"):
            c = load_config(f"configs/mtavae_beat2.py:{row},tiny")
            c.train.steps, c.optim.total_steps, c.train.eval_every = steps, steps, 0
            task = MTAVAETask.for_cache(to_dataclass(MTAVAEConfig, c.model), to_dataclass(LossWeights, c.loss), cache)
            t0 = time.perf_counter()
            out = train(task, to_dataclass(OptimConfig, c.optim), to_dataclass(TrainConfig, c.train), cache,
                        os.path.join(tmp, row), progress=False)
            seconds = time.perf_counter() - t0
            rep = reconstruction_report(task.cfg, out["state"].ema_params, cache, "test")
            rows.append({"benchmark": f"Table 3 row {row} (tiny, {steps} steps, batch 16)", "size": f"{minutes_of(cfg):.0f} min synthetic",
                         "value": round(rep["angle_deg"], 3), "unit": "deg/joint (test)",
                         "rec_geodesic": round(rep["geodesic"], 5), "rec_mse": round(rep["rec_mse"], 6),
                         "train_s": round(seconds, 1)})
    return rows


def minutes_of(cfg) -> float:
    return cfg.speakers * cfg.clips_per_speaker * cfg.clip_seconds / 60
