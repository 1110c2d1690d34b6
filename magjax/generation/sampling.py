"""MMAG sampling: iterative unmasking with the cosine schedule and a DDPM chain per round, in one jitted
function per window shape (``lax.fori_loop`` over rounds, ``lax.scan`` over diffusion steps).

Dimension legend: B batch, L tokens per window, C token channels, K tokens revealed per round (at most).

Each round runs the transformer over the whole window (bidirectional, as in MAR), then denoises only the
tokens that this round reveals — MAR's ``z[mask_to_pred]`` — gathered into a fixed-size slab of K slots
per row (K = the largest number any round reveals, known from the schedule before tracing; slots past
the round's count are ignored), so shapes stay static and the denoiser does ~L/K times less work than
denoising every token every round; the head's adaLN modulations (which depend on t and the condition,
not on the noisy token) are computed for all steps of a round's chain at once, and its per-step products
read kernels stored [out, in] (``chain_weights``). Seed tokens (the first ``n_seed``) are given and never resampled.
With guidance (``cfg > 1``) the slab is doubled into [conditioned; dropped-condition] halves sharing the
same noisy inputs (MAR's ``forward_with_cfg``); the scale follows MAR's "linear" schedule
(1 + (cfg - 1) * revealed / L) or stays constant.

Randomness: each row of a batch draws from its own key (``keys`` [B]), so a sequence gets the same
tokens alone or batched with others. ``window_draws`` materialises every draw the jitted sampler makes
from its keys (the order, each round's x_T and each step's noise), and ``sample_with_draws`` runs the same computation on given
draws, so the torch reference (``magjax.torch_ref.sampling``) can be fed identical ones.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from magjax.core.conventions import PART_NAMES
from magjax.kernels import rows_dense
from magjax.models.diffloss import cfg_forward, chain_weights, from_modulations_t
from magjax.models.diffusion import Diffusion
from magjax.models.mar import MMAG
from magjax.models.masking import hidden_counts, hidden_counts_table, random_orders


@dataclasses.dataclass(frozen=True)
class SamplerConfig:
    """Attributes:
      num_iter: unmasking rounds per window.
      diffusion_steps: respacing of the 1000-step diffusion for sampling (MAR: "100").
      cfg: guidance scale (1 = none); cfg_schedule: "linear" (MAR) or "constant".
      temperature: scales the DDPM step noise (MAR's tau).
      method: "ddpm" (ancestral, MAR) or "ddim" (IDDPM's ``ddim_sample``, ``eta`` 0 = deterministic);
        with "ddim" the respacing ``diffusion_steps`` is the DDIM stride ("ddim50" or "50").
      clip_x0: clamp the predicted x0 to [-clip_x0, clip_x0] at every step (0 = off, MAR's
        ``clip_denoised=False``). Tokens are latents divided by their training std, so 5 only cuts what is
        far outside the data; without it an undertrained model's first step (abar ~ 2e-9) explodes.
      phases: the rounds are run in at most this many phases (``sampler_phases``), each compiled with the
        slab and the encoder width its rounds need; 1 = every round at the largest (one compiled round,
        more work); None = as many as pay for their compile (up to ``MAX_PHASES``: 4 at paper size, 1 for
        the tiny models). The tokens do not depend on it (up to float rounding of the products).
      chain_kernel: the denoiser chains' products on magjax's CPU chain kernel (``magjax.kernels.rows_dense``,
        where it is available) or on XLA's (False); None: what the thread that first calls the sampler has
        chosen (``rows_dense.chosen``). ``Generator`` resolves None when it makes a sampler, so the choice is
        part of its sampler cache's key and of what is compiled, whichever thread traces it.
    """

    num_iter: int = 16
    diffusion_steps: str = "50"
    cfg: float = 1.0
    cfg_schedule: str = "linear"
    temperature: float = 1.0
    method: str = "ddpm"
    eta: float = 0.0
    clip_x0: float = 5.0
    phases: int | None = None
    chain_kernel: bool | None = None

    def __post_init__(self):
        if self.method not in ("ddpm", "ddim"):
            raise ValueError(f"unknown sampling method {self.method!r}: use ddpm or ddim")
        if self.cfg_schedule not in ("linear", "constant"):
            raise ValueError(f"unknown cfg schedule {self.cfg_schedule!r}: use linear or constant")
        if self.num_iter < 1:
            raise ValueError(f"num_iter must be >= 1, got {self.num_iter}")
        if self.phases is not None and self.phases < 1:
            raise ValueError(f"phases must be >= 1, got {self.phases}")

    def describe(self) -> str:
        """The settings in the CLI's words, e.g. ``--num-iter 8 --steps 25 --method ddpm``."""
        extra = "" if self.cfg == 1.0 else f" --cfg {self.cfg:g}"
        return f"--num-iter {self.num_iter} --steps {self.diffusion_steps} --method {self.method}{extra}"


PRESETS = {
    "mar": SamplerConfig(),  # MAR's sampler: 16 rounds x DDPM 50, follows the audio most closely
    # the paper size live on 2 CPU cores (BENCHMARKS.md, "Live gestures"): 6 rounds x DDPM 10 keeps up with 2-s
    # hops (8 x DDPM 15 did not, by a few tenths of a second per hop); on the demo's model it matched the default's
    # FGD, with wrist-loudness r 0.50 against 0.56 and more varied motion ("Speed against quality")
    "live": SamplerConfig(num_iter=6, diffusion_steps="10"),
}


def reveal_slots(scfg: SamplerConfig, free: int) -> tuple[np.ndarray, int]:
    """(hidden counts [num_iter + 1] before each round and after the last, K slots per round)."""
    counts = hidden_counts(scfg.num_iter, free)
    return counts, max(1, int(np.max(counts[:-1] - counts[1:])))


def hinted_reveals(scfg: SamplerConfig, free: int) -> np.ndarray:
    """[num_iter]: the most tokens each round reveals over every free count 0 .. ``free`` (a window with
    known tokens besides its seed has fewer free ones; its schedule is the cosine one over those)."""
    table = hidden_counts_table(scfg.num_iter, free)
    return np.max(table[:, :-1] - table[:, 1:], axis=0)


def draw_slots(scfg: SamplerConfig, free: int, hinted: bool = False) -> int:
    """K, the slots per round of the draws (``window_draws``' layout): the most any round reveals, over
    every free count when ``hinted``."""
    k = reveal_slots(scfg, free)[1]
    return max(k, int(hinted_reveals(scfg, free).max())) if hinted else k


@dataclasses.dataclass(frozen=True)
class Phase:
    """Rounds ``start .. stop - 1`` of a window, run with a slab of ``slots`` tokens (the most any of them
    reveals) and the encoder over the ``seen`` highest ranks of the order (the most any of them can see)."""

    start: int
    stop: int
    slots: int
    seen: int


MAX_PHASES = 4
PHASE_PRICE = 1e9  # multiply-adds per window a phase must save to pay for its compile (~5-10 ms of a CPU window)


def sampler_phases(task, scfg: SamplerConfig, length: int, n_seed: int, hinted: bool = False) -> tuple[Phase, ...]:
    """The rounds in at most ``scfg.phases`` runs of consecutive rounds, split where the multiply-adds of
    the window are fewest: per round, the encoder's over the buffer and the seen tokens
    (``enc_depth x 12 D^2`` each) and the head's chain over the slab (``steps x (5 depth + 2) W^2`` per slot:
    adaLN modulations and the x path). The cosine schedule reveals few tokens early and many late, while
    the visible set grows every round, so one slab and one encoder width for all rounds waste both.
    ``phases=None``: up to ``MAX_PHASES``, each further phase only where it saves ``PHASE_PRICE``.
    ``hinted``: for windows with known tokens anywhere (``known``): the slabs hold the most any free count
    reveals, and the encoder sees every position (a window mostly known sees all of it from round 0)."""
    counts, _ = reveal_slots(scfg, length - n_seed)
    revealed = np.maximum(counts[:-1] - counts[1:], 1).astype(np.int64)  # int64: the costs pass 2^31 at paper size
    seen = np.maximum(length - counts[:-1], 1).astype(np.int64)
    if hinted:
        revealed = np.maximum(hinted_reveals(scfg, length - n_seed), 1).astype(np.int64)
        seen = np.full_like(seen, length)
    cfg, head = task.cfg, task.cfg.diffloss
    enc = cfg.enc_depth * 12 * cfg.width ** 2
    slot = sampler_diffusion(task, scfg).num_steps * (5 * head.depth + 2) * head.width ** 2
    r, most = scfg.num_iter, scfg.phases or MAX_PHASES
    price = PHASE_PRICE if scfg.phases is None else 0.0
    cost = lambda a, b: (b - a) * (enc * (cfg.buffer + seen[a:b].max()) + slot * revealed[a:b].max())
    # best[p][b]: the cheapest split of rounds 0 .. b - 1 into p runs, and where its last run starts
    best = [{0: (0.0, 0)}] + [{} for _ in range(most)]
    for p in range(1, most + 1):
        for b in range(p, r + 1):
            best[p][b] = min((best[p - 1][a][0] + cost(a, b), a) for a in range(p - 1, b) if a in best[p - 1])
    p = min((best[q][r][0] + price * q, q) for q in range(1, min(most, r) + 1))[1]
    bounds, b = [], r
    while p:
        a = best[p][b][1]
        bounds.append((a, b))
        b, p = a, p - 1
    return tuple(Phase(a, b, int(revealed[a:b].max()), int(seen[a:b].max())) for a, b in reversed(bounds))


def sampler_diffusion(task, scfg: SamplerConfig) -> Diffusion:
    """The (respaced) diffusion the sampler steps through."""
    base = task.tcfg
    return Diffusion.create(base.diffusion_steps, base.schedule, respacing=scfg.diffusion_steps, learn_sigma=task.cfg.diffloss.learn_sigma)


def _window(task, scfg: SamplerConfig, n_seed: int, params, low, hubert, word_ids, speaker, seed_tokens, orders, noise,
            known=None, channels=None):
    """The sampler on one window: ``noise(round, i, shape)`` gives round ``round``'s x_T (``i = 0``) and
    the noise of diffusion step t (``i = t + 1``), each [B, K, C]. ``known`` [B, L] bool: the tokens of
    ``seed_tokens`` that are given (default the first ``n_seed``); each row's rounds reveal its other tokens
    on the cosine schedule of their count, in the order of ``orders`` (given ones ranked last). ``channels``
    [B, L, C] bool: channels of hidden tokens given in ``seed_tokens`` (part hints, training-free): every step
    of a chain writes them back, noised to the step's level (the step's own noise, which those channels
    would otherwise not use), and exactly at the last. Returns tokens [B, L, C]: the given ones as they came."""
    model: MMAG = task.model
    diffusion = sampler_diffusion(task, scfg)
    c = task.cfg.token_dim
    guided = scfg.cfg != 1.0
    apply = functools.partial(model.apply, {"params": params})
    b, l, _ = seed_tokens.shape
    hinted = known is not None
    k_max = draw_slots(scfg, l - n_seed, hinted)  # the draws' layout: k_max slots per round
    if known is None:
        known = jnp.broadcast_to(jnp.arange(l)[None] < n_seed, (b, l))
    # each row's schedule: hidden counts before each round of its free tokens [B, R + 1]
    counts = jnp.asarray(hidden_counts_table(scfg.num_iter, l))[l - jnp.sum(known, axis=1)]
    cond = apply(low, hubert, word_ids, method=MMAG.condition)
    hidden0 = ~known
    tokens0 = jnp.where(hidden0[..., None], 0.0, seed_tokens)
    rows = jnp.arange(b)[:, None]
    # the head's time embedding of every step, once per window (it depends on t only)
    y_t = apply(diffusion.model_timesteps(jnp.arange(diffusion.num_steps)), method=_head("time_embedding"))  # [S, W]
    x_path = chain_weights(params["head"])  # kernels [out, in], once per window
    if guided:
        cond2, spk2 = jnp.concatenate([cond, cond]), jnp.concatenate([speaker, speaker])
        drop2 = jnp.concatenate([jnp.zeros((b,), bool), jnp.ones((b,), bool)])

    # a part_hints model also reads the given parts of hidden tokens (their channels and which parts)
    parts_in = channels is not None and model.cfg.part_hints
    if parts_in:
        p = len(PART_NAMES)
        given_parts = jnp.all(channels.reshape(b, l, p, c // p), axis=-1)  # [B, L, P]: a part is given when all its channels are

    def round_(phase: Phase, s, carry):
        tokens, hidden = carry
        k = phase.slots
        encode = orders[:, l - phase.seen:]  # the highest ranks: every token visible in this phase's rounds
        extra = {}
        tok_in = tokens
        if parts_in:
            tok_in = jnp.where(channels & hidden[..., None], seed_tokens, tokens)
            extra = {"given": given_parts & hidden[..., None]}
        if guided:
            extra = {k_: jnp.concatenate([v, v]) for k_, v in extra.items()}
            z = apply(jnp.concatenate([tok_in, tok_in]), jnp.concatenate([hidden, hidden]), cond2, spk2, drop2,
                      jnp.concatenate([encode, encode]), **extra)
        else:
            z = apply(tok_in, hidden, cond, speaker, jnp.zeros((b,), bool), encode, **extra)
        n_next = counts[:, s + 1]  # [B]
        # the positions this round reveals: ranks n_next .. counts[s] - 1 of each row's order
        slot = jnp.arange(k)
        pos = jnp.take_along_axis(orders, jnp.minimum(n_next[:, None] + slot[None], l - 1), axis=1)  # [B, K]
        valid = slot[None] < (counts[:, s] - n_next)[:, None]
        halves = 2 if guided else 1
        zk = jnp.take_along_axis(z.reshape(halves, b, l, -1), jnp.broadcast_to(pos[None, :, :, None], (halves, b, k, 1)), axis=2)
        zr = zk.reshape(halves * b * k, -1)
        n = b * k
        # guidance per row (a row's scale follows its own revealed share), one per slab token: [B * K, 1]
        scale = jnp.repeat(1.0 + (scfg.cfg - 1.0) * (l - n_next) / l, k)[:, None] if scfg.cfg_schedule == "linear" else scfg.cfg

        # everything of the head that does not depend on x, for all steps of this round's chain at once:
        # the time + condition embedding (as SimpleMLPAdaLN adds them) and its adaLN modulations
        y_c = apply(zr, method=_head("condition_embedding"))  # [halves * B * K, W]
        if channels is not None:  # the slab tokens' given channels and their values [B * K, C]
            kept = jnp.take_along_axis(channels, pos[..., None], axis=1).reshape(n, c)
            x0_kept = jnp.take_along_axis(seed_tokens, pos[..., None], axis=1).reshape(n, c)
        mods = apply(y_t[:, None] + y_c[None], method=_head("modulations"))  # each [S, halves * B * K, .]

        def step(x, t_):
            t = jnp.full((n,), t_, jnp.int32)
            mod = [m[t_] for m in mods]
            if guided:
                out = cfg_forward(lambda xx, tt, cc: from_modulations_t(x_path, xx, mod),
                                  jnp.concatenate([x, x]), None, None, scale, c)[:n]
            else:
                out = from_modulations_t(x_path, x, mod)
            eps = noise(s, t_ + 1, (b, k_max, c))[:, :k].reshape(n, c)
            if scfg.method == "ddim":
                x_prev = diffusion.ddim_sample(out, x, t, eps, scfg.eta, scfg.clip_x0)
            else:
                x_prev = diffusion.p_sample(out, x, t, eps, scfg.temperature, scfg.clip_x0)
            if channels is not None:
                level = jnp.where(t_ == 0, x0_kept, diffusion.q_sample(x0_kept, jnp.maximum(t - 1, 0), eps))
                x_prev = jnp.where(kept, level, x_prev)
            return x_prev, None

        x_T = noise(s, 0, (b, k_max, c))[:, :k].reshape(n, c)
        x, _ = jax.lax.scan(step, x_T, jnp.arange(diffusion.num_steps - 1, -1, -1))
        target = jnp.where(valid, pos, l)  # out of range: dropped
        tokens = tokens.at[rows, target].set(x.reshape(b, k, c), mode="drop")
        hidden = hidden.at[rows, target].set(False, mode="drop")
        return tokens, hidden

    carry = (tokens0, hidden0)
    for phase in sampler_phases(task, scfg, l, n_seed, hinted):
        carry = jax.lax.fori_loop(phase.start, phase.stop, functools.partial(round_, phase), carry)
    return carry[0]


def _head(name: str):
    """``method=`` for ``MMAG.apply`` calling the diffusion head's ``name``."""
    return lambda module, *args: getattr(module.head, name)(*args)


def _row_keys(keys):
    """Per-row keys [B] -> (order keys [B], loop keys [B]): each row draws from its own key, so a row's
    draws do not depend on the batch it rides in."""
    split = jax.vmap(jax.random.split)(keys)
    return split[:, 0], split[:, 1]


def _rows_noise(k_loops):
    """``noise(round, i, (B, K, C))``: row b's [K, C] from its loop key, folded with the round and i."""
    return lambda s, i, shape: jax.vmap(lambda kl: jax.random.normal(jax.random.fold_in(jax.random.fold_in(kl, s), i), shape[1:]))(k_loops)


def _rows_orders(k_orders, l: int, n_seed: int, known=None):
    if known is None:
        return jax.vmap(lambda ko: random_orders(ko, 1, l, n_seed)[0])(k_orders)
    return jax.vmap(lambda ko, kn: random_orders(ko, 1, l, known=kn[None])[0])(k_orders, known)


def make_window_sampler(task, scfg: SamplerConfig, n_seed: int, hinted: bool = False):
    """``sample(params, low [B,L,Fl], hubert, word_ids, speaker [B], seed_tokens [B,L,C], keys [B]) -> [B, L, C]``
    (jitted; compiled once per batch/window shape). Row b's draws come from ``keys[b]`` alone, so its tokens
    are what it gets sampled alone with that key (up to float rounding of the batched products).

    ``hinted``: ``sample(..., keys, known [B, L] bool, channels [B, L, C] bool or None)``, the tokens of
    ``seed_tokens`` given anywhere in the window (the first ``n_seed`` among them) and the given channels of
    the others (``_window``): one compiled program for every known set (two with ``channels``). A row whose
    known set is its first ``n_seed`` gets the tokens of the plain sampler (up to float rounding)."""

    if not hinted:
        @jax.jit
        def sample(params, low, hubert, word_ids, speaker, seed_tokens, keys):
            l = seed_tokens.shape[1]
            k_orders, k_loops = _row_keys(keys)
            orders = _rows_orders(k_orders, l, n_seed)
            with rows_dense.chosen(scfg.chain_kernel):
                return _window(task, scfg, n_seed, params, low, hubert, word_ids, speaker, seed_tokens, orders,
                               _rows_noise(k_loops))

        return sample

    @jax.jit
    def sample_hinted(params, low, hubert, word_ids, speaker, seed_tokens, keys, known, channels=None):
        l = seed_tokens.shape[1]
        k_orders, k_loops = _row_keys(keys)
        orders = _rows_orders(k_orders, l, n_seed, known)
        with rows_dense.chosen(scfg.chain_kernel):
            return _window(task, scfg, n_seed, params, low, hubert, word_ids, speaker, seed_tokens, orders,
                           _rows_noise(k_loops), known, channels)

    return sample_hinted


def window_draws(task, scfg: SamplerConfig, n_seed: int, keys, known=None) -> dict:
    """Every draw ``make_window_sampler``'s function makes from ``keys`` [B] (one key per row), as arrays:
    ``orders`` [B, L] (each row's positions by rank; hidden tokens are revealed from the highest rank down),
    ``x_T`` [R, B, K, C] and ``noise`` [R, S, B, K, C] (``noise[r, t]`` for diffusion step t of round r).
    ``known`` [B, L]: the hinted sampler's draws for that known set."""
    l, c = task.cfg.length, task.cfg.token_dim
    k = draw_slots(scfg, l - n_seed, known is not None)
    k_orders, k_loops = _row_keys(keys)
    noise = _rows_noise(k_loops)
    b = len(keys)
    steps = sampler_diffusion(task, scfg).num_steps
    x_T = jnp.stack([noise(s, 0, (b, k, c)) for s in range(scfg.num_iter)])
    eps = jnp.stack([jnp.stack([noise(s, t + 1, (b, k, c)) for t in range(steps)]) for s in range(scfg.num_iter)])
    known = None if known is None else jnp.asarray(known, bool)
    return {"orders": _rows_orders(k_orders, l, n_seed, known), "x_T": x_T, "noise": eps}


def sample_with_draws(task, scfg: SamplerConfig, n_seed: int, params, low, hubert, word_ids, speaker, seed_tokens, draws,
                      known=None, channels=None) -> jax.Array:
    """The window sampler on explicit draws (``window_draws``'s layout): equal to the jitted sampler with the
    keys the draws came from (the hinted one with ``known``)."""
    x_T, eps = draws["x_T"], draws["noise"]
    noise = lambda s, i, shape: jnp.where(i == 0, x_T[s], eps[s, jnp.maximum(i - 1, 0)])
    known = None if known is None else jnp.asarray(known, bool)
    channels = None if channels is None else jnp.asarray(channels, bool)
    return _window(task, scfg, n_seed, params, low, hubert, word_ids, speaker, seed_tokens, draws["orders"], noise, known, channels)
