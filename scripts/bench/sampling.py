"""``sampling``: 60 s of speech -> BEAT2 npz at the paper-size config with the default sampler (first call and
warm), its split (features, the sampler's own transformer passes and denoiser chains, decoding), one window
against the torch reference sampler on the same draws, and the chain's floor from the machine's ceilings."""

from __future__ import annotations

import dataclasses
import tempfile
import time

from scripts.bench.fixtures import bench_generator, speech_wav
from scripts.bench.hardware import bandwidths, gemm_ceiling
from scripts.bench.timing import median_time


def _one_layout(x_path):
    """``chain_weights`` without the chain kernel's packed copies: the x path's weights once."""
    if isinstance(x_path, dict):
        return {k: _one_layout(v) for k, v in x_path.items() if k != "packed"}
    return [_one_layout(v) for v in x_path] if isinstance(x_path, list) else x_path


def _slab_chain(program, slots: int, noise, k_max: int):
    """``(params, window inputs) -> tokens``: the library's denoiser chain (``WindowProgram.chain``) of one round's
    slab of ``slots`` tokens of one row (the transformer's output at them zero), jitted."""
    import jax
    import jax.numpy as jnp

    z = jnp.zeros((1, 1, slots, program.model.cfg.width))
    pos, n_next = jnp.arange(slots)[None], jnp.zeros((1,), jnp.int32)
    return jax.jit(lambda p, w: program.chain(p, w, z, pos, n_next, 0, noise, k_max))


def window_gflop(model, params, scfg, b: int) -> float:
    """GFLOP of the weight products in one window-sampler call of ``b`` rows (2 per multiply-add): every
    round's transformer pass (the encoder over the buffer and the tokens its phase sees, the decoder over
    L + buffer) and its chain over its phase's slab (the adaLN modulations of every step, and each step's
    x path). Attention scores, norms and the fusion block (once per window) are left out: a lower bound."""
    import jax

    from magjax.generation.sampling import sampler_phases, sampler_process
    from magjax.models.diffloss import chain_weights

    count = lambda tree: sum(a.size for a in jax.tree.leaves(tree))
    enc = count({k: v for k, v in params.items() if k.startswith("encoder_blocks_")})
    dec = count({k: v for k, v in params.items() if k.startswith("decoder_blocks_")})
    head = params["head"]
    ada = sum(count(head[k]["adaLN_modulation_1"]) for k in head if k.startswith("res_blocks_"))
    ada += count(head["final_layer"]["adaLN_modulation_1"])
    x_path = count(_one_layout(jax.eval_shape(lambda h: chain_weights(h, False), head)))
    l, nb = model.cfg.length, model.cfg.buffer
    steps = sampler_process(model, scfg).num_steps
    per_round = lambda p: enc * (nb + p.seen) + dec * (nb + l) + p.slots * steps * (ada + x_path)
    return 2 * b * sum((p.stop - p.start) * per_round(p) for p in sampler_phases(model, scfg, l, model.seed_frames)) / 1e9


def chain_floor(head: dict, k: int, steps: int, n_x: int) -> dict:
    """The least time one DDPM chain of ``steps`` steps on ``k`` tokens can take on this machine, as the sampler
    runs it: the time and condition embeddings and every step's adaLN modulations in one pass (their weights
    read once, their multiply-adds on ``steps`` x ``k`` rows), then per step the x path (``n_x`` bytes:
    ``chain_weights``' kernels once, read every step) on k rows and that step's modulations. Bytes are read at
    the bandwidth of where each group fits (``bandwidths``), multiply-adds at ``gemm_ceiling``; the floor is the
    larger of the two times."""
    import jax

    groups = {"x path": 0, "modulations": 0, "time": 0, "condition": 0}
    macs = dict(groups)
    n_bytes = dict(groups)
    mod_width = 0
    for path, a in jax.tree_util.tree_flatten_with_path(head)[0]:
        name = "/".join(str(getattr(p, "key", p)) for p in path)
        group = ("modulations" if "adaLN" in name else "time" if name.startswith("time_embed") else
                 "condition" if name.startswith("cond_embed") else "x path")
        n_bytes[group] += a.size * a.dtype.itemsize
        if a.ndim == 2:
            macs[group] += a.size
        elif group == "modulations":  # a modulation's bias: its output width
            mod_width += a.shape[-1]
    activations = steps * k * mod_width * 4  # every step's modulations: written once, read by their step
    flops = 2 * (steps * k * (macs["x path"] + macs["modulations"]) + steps * macs["time"] + k * macs["condition"])
    once = n_bytes["modulations"] + n_bytes["time"] + n_bytes["condition"]
    bw_x, bw_once, bw_act = bandwidths(n_x), bandwidths(once), bandwidths(activations)
    gb = lambda b: b / 1e9
    t_bytes = steps * gb(n_x) / bw_x["gb_per_s"] + gb(once) / bw_once["gb_per_s"] + 2 * gb(activations) / bw_act["gb_per_s"]
    ceiling = gemm_ceiling()
    t_flops = flops / (ceiling * 1e9)
    return {"s": max(t_bytes, t_flops), "x_path_mb": round(n_x / 1e6, 1), "x_path_from": bw_x["fits"],
            "once_mb": round(once / 1e6, 1), "once_from": bw_once["fits"], "modulations_out_mb": round(activations / 1e6, 1),
            "memory_gb_per_s": bw_x["memory_gb_per_s"], "cache_gb_per_s": bw_x["cache_gb_per_s"], "llc_mb": bw_x["llc_mb"],
            "bytes_floor_ms_per_step": round(1e3 * t_bytes / steps, 3), "gflop_per_step": round(flops / steps / 1e9, 3),
            "compute_floor_ms_per_step": round(1e3 * t_flops / steps, 3), "gemm_ceiling_gflop_per_s": round(ceiling, 1),
            "bound": "bytes" if t_bytes >= t_flops else "compute"}


def first_window(model, gen, audio):
    """One row's first window of ``audio`` as the sampler takes it: ``WindowGiven(low [1, L, F], hubert [1, L, H],
    word_ids [1, L], speaker [1], seed_tokens [1, L, C])`` (speaker 0, a zero seed)."""
    import numpy as np

    from magjax.generation.sampling import WindowGiven

    l, c = model.cfg.length, model.cfg.token_dim
    feats = gen.features(audio[: 3 * 16000], l)
    low, hub, words = model.audio_text({k: v[:l][None] for k, v in feats.items()})
    return WindowGiven(low, hub, words, np.zeros(1, np.int32), np.zeros((1, l, c), np.float32))


def jax_window_s(model, params, scfg, given, repeats: int = 3) -> float:
    """Warm seconds of one window through magjax's jitted sampler (``make_window_sampler``), the median of
    ``repeats``; key 0."""
    import jax

    from magjax.generation.sampling import make_window_sampler

    sample, key = make_window_sampler(model, scfg, model.seed_frames), jax.random.key(0)[None]
    sample(params, *given, key).block_until_ready()
    return median_time(lambda: sample(params, *given, key).block_until_ready(), repeats)


def torch_window_s(model, params, scfg, given, repeats: int = 3, visible_only: bool = True) -> float:
    """Seconds of the same window through the torch reference sampler (eager; ``visible_only``: MAR's encoder of
    the visible tokens, else every position key-masked) on the jitted sampler's draws for key 0, the median of
    ``repeats`` after one warm-up call."""
    import jax
    import numpy as np
    import torch

    from magjax.generation.sampling import window_draws
    from magjax.torch_ref import mmag as tref
    from magjax.torch_ref.parity import load_twin
    from magjax.torch_ref.sampling import sample_window

    twin = load_twin(tref.MMAG(model.cfg), params).eval()
    draws = jax.tree.map(np.asarray, window_draws(model, scfg, model.seed_frames, jax.random.key(0)[None]))
    tt = lambda a: torch.from_numpy(np.array(a))
    run = lambda: sample_window(twin, scfg, model.seed_frames, tt(given.low), tt(given.hubert), tt(given.word_ids).long(),
                                tt(given.speaker).long(), tt(given.seed_tokens), draws, diffusion_steps=model.diffusion_steps,
                                visible_only=visible_only)
    run()
    return median_time(run, repeats)


def bench_sampling(quick: bool) -> list[dict]:
    """60 s of speech to gestures at the paper-size config (random weights) with the default sampler: the
    wall time (cold and warm), its split, and the torch reference sampler on the same windows (``quick``: 5 s at
    tiny size, 4 rounds x 10 steps)."""
    import jax
    import numpy as np

    from magjax.generation.generator import parts_to_poses
    from magjax.generation.sampling import (
        SamplerConfig,
        WindowGiven,
        WindowProgram,
        make_window_sampler,
        reveal_slots,
        rows_noise,
        sampler_phases,
    )
    from magjax.kernels import rows_dense
    from magjax.models.diffloss import chain_weights

    size = "tiny" if quick else "paper"
    seconds = 5 if quick else 60
    scfg = SamplerConfig(num_iter=4, diffusion_steps="10") if quick else SamplerConfig()  # --quick: a smoke run's sampler
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        model, params, gen, label = bench_generator(size, tmp)
        label += f", {'quick' if quick else 'default'} sampler ({scfg.num_iter} rounds x {scfg.diffusion_steps} DDPM steps)"
        audio = speech_wav(tmp, seconds)
        t0 = time.perf_counter()
        gen.generate(audio, speaker=0, sampler=scfg)
        cold = time.perf_counter() - t0
        t0 = time.perf_counter()
        motion = gen.generate(audio, speaker=0, sampler=scfg)
        warm = time.perf_counter() - t0
        n = motion.num_frames
        rows.append({"benchmark": f"{seconds} s of speech -> BEAT2 npz (Generator.generate), first call", "size": label,
                     "value": round(cold, 2), "unit": "s wall (compiles included)"})
        rows.append({"benchmark": f"{seconds} s of speech -> BEAT2 npz (Generator.generate), warm", "size": label,
                     "value": round(warm, 2), "unit": "s wall", "rtf": round(seconds / warm, 2)})

        # the split: each part timed alone, warm, at the shapes generate uses
        l, c, n_seed = model.cfg.length, model.cfg.token_dim, model.seed_frames
        windows = max(1, int(np.ceil((n - n_seed) / (l - n_seed))))
        feats = gen.features(audio, n)
        t_feat = median_time(lambda: gen.features(audio, n), 1)
        low, hub, words = model.audio_text({k: v[:l][None] for k, v in feats.items()})
        spk = np.zeros(1, np.int32)
        seed_tok = np.zeros((1, l, c), np.float32)
        # the sampler's own pieces (magjax.generation.sampling), each jitted alone on one row's window
        known, orders = np.arange(l)[None] < n_seed, np.arange(l, dtype=np.int32)[None]
        program = WindowProgram(model, dataclasses.replace(scfg, chain_kernel=rows_dense.resolve(scfg.chain_kernel)), n_seed)
        diffusion = program.diffusion
        given = WindowGiven(low, hub, words, spk, seed_tok)
        w, state = jax.jit(lambda p: program.inputs(p, given, orders, known, None))(params)
        noise = rows_noise(jax.random.key(0)[None])
        phases = sampler_phases(model, scfg, l, n_seed)
        _, k = reveal_slots(scfg, l - n_seed)
        t_pass = t_chains = 0.0  # one window's transformer passes and chains: each phase's, times its rounds
        for ph in phases:
            one_pass = jax.jit(lambda p, w_, st, ph=ph: program.transformer_pass(p, w_, st, ph))
            one_pass(params, w, state).block_until_ready()
            t_pass += (ph.stop - ph.start) * median_time(lambda: one_pass(params, w, state).block_until_ready(), 5)
            slab = _slab_chain(program, ph.slots, noise, k)
            slab(params, w).block_until_ready()
            t_chains += (ph.stop - ph.start) * median_time(lambda: slab(params, w).block_until_ready(), 5)
        largest = _slab_chain(program, k, noise, k)  # the largest slab: the step against its floor
        largest(params, w).block_until_ready()
        t_chain = median_time(lambda: largest(params, w).block_until_ready(), 5)
        x_path = _one_layout(jax.eval_shape(lambda h: chain_weights(h, False), params["head"]))
        floor = chain_floor(params["head"], k, diffusion.num_steps, n_x=sum(a.size * a.dtype.itemsize for a in jax.tree.leaves(x_path)))
        latents = np.zeros((n, c), np.float32)
        parts_to_poses(gen.decode_chunked(latents), gen.model.codec.specs)
        t_dec = median_time(lambda: parts_to_poses(gen.decode_chunked(latents), gen.model.codec.specs), 3)
        sample = make_window_sampler(model, scfg, n_seed)
        key = jax.random.key(0)[None]  # one row, one key
        sample(params, low, hub, words, spk, seed_tok, key).block_until_ready()
        t_window = median_time(lambda: sample(params, low, hub, words, spk, seed_tok, key).block_until_ready(), 3)
        slabs = "/".join(str(ph.slots) for ph in phases)
        split = {"features (MFCC, onsets, HuBERT)": t_feat, f"transformer passes ({windows} windows x {scfg.num_iter})": t_pass * windows,
                 f"denoiser chains ({windows} x {scfg.num_iter} x {diffusion.num_steps} steps, slabs of {slabs} "
                 f"tokens)": t_chains * windows,
                 f"VAE decoding + pose conversion ({n} frames)": t_dec}
        for name, t in split.items():
            rows.append({"benchmark": f"split: {name}", "size": label, "value": round(t, 2), "unit": "s", "share": round(t / warm, 2)})
        one = make_window_sampler(model, dataclasses.replace(scfg, phases=1), n_seed)  # every round at the largest slab
        one(params, low, hub, words, spk, seed_tok, key).block_until_ready()
        t_one = median_time(lambda: one(params, low, hub, words, spk, seed_tok, key).block_until_ready(), 3)
        kernel = {}
        if rows_dense.available():  # the same sampler compiled on XLA's products only (the chain kernel off)
            xla = make_window_sampler(model, dataclasses.replace(scfg, chain_kernel=False), n_seed)
            xla(params, low, hub, words, spk, seed_tok, key).block_until_ready()
            t_xla = median_time(lambda: xla(params, low, hub, words, spk, seed_tok, key).block_until_ready(), 3)
            kernel = {"xla_products_s": round(t_xla, 3), "vs_xla_products": round(t_xla / t_window, 2)}
        rows.append({"benchmark": "one window (jitted sampler, warm)", "size": label, "value": round(t_window, 3), "unit": "s",
                     "gflop": round(window_gflop(model, params, scfg, 1), 1), "phases": len(sampler_phases(model, scfg, l, n_seed)),
                     "one_phase_s": round(t_one, 3), "one_phase_gflop": round(window_gflop(model, params,
                                                                                           dataclasses.replace(scfg, phases=1), 1), 1),
                     "vs_one_phase": round(t_one / t_window, 2), "chain_kernel": rows_dense.available(), **kernel})
        rows.append({"benchmark": f"denoiser step vs its floor (every weight it reads, its multiply-adds), {k} tokens", "size": label,
                     "value": round(1e3 * t_chain / diffusion.num_steps, 3), "unit": "ms per step (modulations included)",
                     "floor_ms": round(1e3 * floor["s"] / diffusion.num_steps, 3), "vs_floor": round(t_chain / floor["s"], 2),
                     **{key: v for key, v in floor.items() if key != "s"},
                     "chains_floor_s": round(floor["s"] * windows * scfg.num_iter, 1)})
        try:
            import torch
        except ImportError as exc:  # no torch extra
            rows.append({"benchmark": "torch reference sampler", "size": label, "value": "skipped", "unit": str(exc)[:80]})
            return rows
        repeats = 3  # as the JAX window's
        t_torch = {visible: torch_window_s(model, params, scfg, given, repeats, visible_only=visible)
                   for visible in (True, False)}  # MAR's encoder (the visible tokens only), and every position key-masked
        rows.append({"benchmark": "one window (torch reference sampler, eager, visible-only encoder as MAR's, same draws)", "size": label,
                     "value": round(t_torch[True], 3), "unit": "s", "repeats": repeats,
                     "jax_speedup": round(t_torch[True] / t_window, 2), "jax_one_phase_speedup": round(t_torch[True] / t_one, 2),
                     "key_masked_encoder_s": round(t_torch[False], 3), "torch_60s_estimate_s": round(t_torch[True] * windows, 1),
                     "torch_threads": torch.get_num_threads()})
    return rows
