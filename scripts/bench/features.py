"""``features``: seconds of audio per second for MFCC, onset/amplitude, HuBERT and CLAP (tiny, and the real
architectures with random weights), and ``magjax prepare`` on the default synthetic corpus."""

from __future__ import annotations

import os
import tempfile
import time

from scripts.bench.timing import median_time


def bench_features(quick: bool) -> list[dict]:
    import numpy as np

    from magjax.data.prepare import prepare
    from magjax.features import audio as afeat
    from magjax.features.clap import ClapEmbedder
    from magjax.features.hubert import HubertFeatures
    from magjax.readers.configs import Beat2DataConfig, PrepareConfig, SyntheticConfig
    from magjax.readers.synthetic import make_synthetic_corpus
    from magjax.testing.random_models import make_random_clap, make_random_hubert

    rows = []
    seconds = 5 if quick else 60
    audio = (0.1 * np.random.default_rng(0).normal(size=16000 * seconds)).astype(np.float32)
    n = seconds * 30
    afeat.mfcc(audio[:16000], 16000, 30)  # numba warm-up
    afeat.onset_amplitude(audio[:16000], 16000, 30)
    for name, fn in (("MFCC (40)", lambda: afeat.mfcc(audio, 16000, n)),
                     ("onset + amplitude", lambda: afeat.onset_amplitude(audio, 16000, n))):
        t = median_time(fn, 3)
        rows.append({"benchmark": name, "size": f"{seconds} s audio", "value": round(seconds / t, 1), "unit": "s audio / s"})
    sizes = ("tiny",) if quick else ("tiny", "base")
    with tempfile.TemporaryDirectory() as tmp:
        for size in sizes:
            path = str(make_random_hubert(os.path.join(tmp, f"hubert_{size}"), size=size))
            for backend, label in (("torch", "torch CPU"), ("flax", "magjax Flax, jit CPU")):
                ext = HubertFeatures(path, backend=backend)
                ext(audio, n)  # warm-up (the Flax backend compiles its bucketed shapes here)
                t = median_time(lambda: ext(audio, n), 1 if size == "base" else 3)
                rows.append({"benchmark": f"HuBERT {size} (random weights, {label})", "size": f"{seconds} s audio, 30 s chunks",
                             "value": round(seconds / t, 2), "unit": "s audio / s"})
            emb = ClapEmbedder(str(make_random_clap(os.path.join(tmp, f"clap_{size}"), ["hello world"] * 20, size=size)))
            clips = [audio[i * 34133 : (i + 1) * 34133] for i in range(min(16, len(audio) // 34133))]
            emb.embed_audio(clips[:1], 16000)
            t = median_time(lambda: emb.embed_audio(clips, 16000), 1 if size == "base" else 3)
            rows.append({"benchmark": f"CLAP audio {size} (random weights, torch CPU)", "size": f"{len(clips)} windows of 64 frames",
                         "value": round(len(clips) * 34133 / 16000 / t, 2), "unit": "s audio / s"})
        cfg = SyntheticConfig(speakers=2, minutes=0.6, clip_seconds=12.0) if quick else SyntheticConfig()
        root = os.path.join(tmp, "corpus")
        make_synthetic_corpus(root, cfg)
        t0 = time.perf_counter()
        prepare(Beat2DataConfig(root=root), PrepareConfig(), os.path.join(tmp, "cache"), progress=False)
        minutes = cfg.speakers * cfg.clips_per_speaker * cfg.clip_seconds / 60
        rows.append({"benchmark": "magjax prepare (motion, MFCC, onset+amp, word ids), cold", "size": f"{minutes:.1f} min synthetic corpus",
                     "value": round(time.perf_counter() - t0, 2), "unit": "s"})
    return rows
