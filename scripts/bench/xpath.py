"""The denoiser's x path against its floor: one DDPM step's products on a few rows, in every GEMM library at
hand, side by side in one run.

    python -m scripts.bench xpath                      # paper-size head (W 1024, depth 3, C 192)
    python -m scripts.bench xpath --rows 1 3 6 12 24 --json xpath.json

A step of a sampler's chain multiplies K rows (the slab's tokens, doubled with guidance) by the head's x-path
kernels: input_proj C->W, per residual block W->W twice, the final W->2C (27.5 MB in fp32 at paper size).
Each kernel serves only K rows, so a step can be no faster than one read of those weights at this machine's
read bandwidth (the read floor: bytes / GB/s, measured by ``bench.hardware.bandwidths`` from memory, a buffer well past
the last-level cache, and from cache, a buffer of the weights' size; the floor takes the one the weights fit
in, and both are printed) or than its multiply-adds at the machine's GEMM rate (the compute floor,
``bench.hardware.gemm_ceiling``). This script times the products alone (silu between them, as in the head; 50 steps in
one ``lax.scan`` for jax) with the kernels stored [out, in] (``chain_weights``' layout) and [in, out], the same
chain in numpy (its BLAS) and torch, and the head's whole step (``from_modulations_t``, LayerNorm and
modulation included) on XLA's products and on magjax's chain kernel (``magjax.kernels.rows_dense``: the kernels
packed once, read once per product), for each row count. From 2 rows on, a GEMM packs its B operand (the
weights) into tiles before multiplying, which costs another read and write of every kernel at every step.
"""

from __future__ import annotations

import functools
import json

import jax
import jax.numpy as jnp
import numpy as np

from scripts.bench.timing import topic_parser

STEPS = 50


def _best(fn, repeats: int = 5) -> float:
    """Median of ``repeats`` timed calls after one warm-up call (the compile, for jax)."""
    from scripts.bench.timing import median_time

    fn()
    return median_time(fn, repeats)


def kernel_shapes(width: int, depth: int, token_dim: int, learn_sigma: bool = True) -> list[tuple[int, int]]:
    """The x path's kernels as (out, in), in the order a step applies them."""
    out = 2 * token_dim if learn_sigma else token_dim
    return [(width, token_dim)] + [(width, width)] * (2 * depth) + [(out, width)]


def run(rows: list[int], width: int, depth: int, token_dim: int) -> list[dict]:
    from scripts.bench.hardware import bandwidths, gemm_ceiling

    shapes = kernel_shapes(width, depth, token_dim)
    rng = np.random.default_rng(0)
    w_oi = [(rng.standard_normal(s) / np.sqrt(s[1])).astype(np.float32) for s in shapes]
    w_io = [np.ascontiguousarray(w.T) for w in w_oi]
    n_bytes = sum(w.nbytes for w in w_oi)
    macs = sum(o * i for o, i in shapes)
    bw = bandwidths(n_bytes)  # GB/s from memory and from cache, and which of them the weights fit in
    t_read = n_bytes / (bw["gb_per_s"] * 1e9)
    ceiling = gemm_ceiling()  # GFLOP/s of a large fp32 product in jax on this machine

    from magjax.kernels import rows_dense

    def jax_chain(layout: str):
        def product(x, w):
            if layout == "kernel":  # magjax's chain kernel on the packed kernels (w: packed, zero bias)
                return rows_dense.rows_dense(x, *w)
            if layout == "rows":  # one matrix-vector product per row
                return jnp.stack([w @ x[i] for i in range(x.shape[0])])
            return jnp.einsum("ni,oi->no", x, w) if layout == "oi" else x @ w

        def chain(ws, x):
            def step(x, _):
                for w in ws:
                    x = product(x, w)
                    x = jax.nn.silu(x) if x.shape[1] == width else x[:, :token_dim]
                return x, None
            return jax.lax.scan(step, x, None, length=STEPS)[0]
        if layout == "kernel":
            ws = [(rows_dense.pack(jnp.asarray(w)), jnp.zeros((w.shape[1],), jnp.float32)) for w in w_io]
        else:
            ws = [jnp.asarray(w) for w in (w_io if layout == "io" else w_oi)]
        f = jax.jit(chain)  # the kernels as arguments, as the sampler has them (not constants of the program)
        return lambda x: f(ws, x).block_until_ready()

    def numpy_chain(x):
        for _ in range(STEPS):
            h = x
            for w in w_oi:
                h = h @ w.T
                h = h / (1.0 + np.exp(-h)) * 1.0 if h.shape[1] == width else h[:, :token_dim]
            x = h

    from magjax.models.configs import DiffLossConfig
    from magjax.models.diffloss import SimpleMLPAdaLN, chain_weights, from_modulations_t

    head = SimpleMLPAdaLN(DiffLossConfig(token_dim=token_dim, width=width, depth=depth))
    try:
        import torch
        torch_ws = [torch.from_numpy(w) for w in w_oi]
    except ImportError:
        torch = None
    jax_oi, jax_io, jax_rows = jax_chain("oi"), jax_chain("io"), jax_chain("rows")
    jax_kernel = jax_chain("kernel") if rows_dense.available() else None
    measured = []
    for n in rows:
        x = np.ones((n, token_dim), np.float32)
        xj = jnp.asarray(x)
        params = head.init(jax.random.key(0), xj, jnp.zeros((n,), jnp.int32), jnp.zeros((n, head.cfg.cond_dim)))["params"]
        mods = head.apply({"params": params}, jnp.zeros((n, width)), method=SimpleMLPAdaLN.modulations)

        def whole(p, x, kernel):
            wts = chain_weights(p, kernel)
            return jax.lax.scan(lambda x, _: (from_modulations_t(wts, x, mods)[:, :token_dim], None), x, None, length=STEPS)[0]

        with_kernel = jax.jit(functools.partial(whole, kernel=rows_dense.resolve(None)))  # the chain kernel where it runs
        with_kernel(params, xj)
        xla_only = jax.jit(functools.partial(whole, kernel=False))  # XLA's products only
        xla_only(params, xj)
        times = {"jax, kernels [out, in]": _best(lambda: jax_oi(xj)),
                 "jax, kernels [in, out]": _best(lambda: jax_io(xj)),
                 "jax, one matrix-vector product per row": _best(lambda: jax_rows(xj)),
                 "jax, the head's whole step, XLA's products": _best(lambda: xla_only(params, xj).block_until_ready())}
        if rows_dense.available():
            times["magjax chain kernel (rows_dense)"] = _best(lambda: jax_kernel(xj))
            times["jax, the head's whole step, chain kernel (the sampler's)"] = _best(lambda: with_kernel(params, xj).block_until_ready())
        times[f"numpy ({np.__version__}, its BLAS)"] = _best(lambda: numpy_chain(x), 3)
        if torch is not None:
            def torch_chain():
                with torch.no_grad():
                    h = torch.from_numpy(x)
                    for _ in range(STEPS):
                        for w in torch_ws:
                            h = torch.nn.functional.linear(h, w)
                            h = torch.nn.functional.silu(h) if h.shape[1] == width else h[:, :token_dim]
            times[f"torch {torch.__version__}"] = _best(torch_chain, 3)
        measured.append((n, times))
    out = []
    for n, times in measured:
        compute_floor = 2 * macs * n / (ceiling * 1e9)
        floor = max(t_read, compute_floor)
        for name, t in times.items():
            step = t / STEPS
            # four significant digits, not fixed decimals: a small head's floor is under a microsecond
            out.append({"rows": n, "library": name, "ms_per_step": float(f"{1e3 * step:.4g}"), "floor_ms": float(f"{1e3 * floor:.4g}"),
                        "vs_floor": round(step / floor, 2), "gflop_per_s": round(2 * macs * n / step / 1e9, 1)})
        print(f"rows {n}: floor {1e3 * floor:.3f} ms (read from {bw['fits']} {1e3 * t_read:.3f}, compute {1e3 * compute_floor:.3f})",
              flush=True)
        for r in out[-len(times):]:
            print(f"  {r['ms_per_step']:7.3f} ms  {r['vs_floor']:5.2f}x floor  {r['gflop_per_s']:6.1f} GFLOP/s  {r['library']}", flush=True)
    out.append({"weights_mb": round(n_bytes / 1e6, 3), "llc_mb": bw["llc_mb"], "weights_fit_in": bw["fits"],
                "memory_gb_per_s": bw["memory_gb_per_s"], "cache_gb_per_s": bw["cache_gb_per_s"],
                "read_floor_from_memory_ms": round(1e3 * n_bytes / (bw["memory_gb_per_s"] * 1e9), 5),
                "read_floor_from_cache_ms": round(1e3 * n_bytes / (bw["cache_gb_per_s"] * 1e9), 5),
                "read_floor_ms": round(1e3 * n_bytes / (round(bw["gb_per_s"], 1) * 1e9), 5), "gemm_ceiling_gflop_per_s": round(ceiling, 1)})
    return out


def main(argv=None) -> int:
    ap = topic_parser("xpath", __doc__.split("\n\n")[0])
    ap.add_argument("--rows", type=int, nargs="+", default=[1, 3, 6, 12], help="rows per product (slab tokens x guidance halves)")
    ap.add_argument("--width", type=int, default=1024, help="the head's width W (paper: 1024)")
    ap.add_argument("--depth", type=int, default=3, help="the head's residual blocks (paper: 3)")
    ap.add_argument("--token-dim", type=int, default=192, help="token channels C (paper: 192)")
    ap.add_argument("--json", help="also write the rows here")
    args = ap.parse_args(argv)
    rows = run(args.rows, args.width, args.depth, args.token_dim)
    print(json.dumps(rows[-1]))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0
