"""MMAG sampling: iterative unmasking with the cosine schedule and a per-token chain per round (DDPM or DDIM for
MAR's diffusion head; Euler or Heun for a flow-matching head; the average velocity's steps for a MeanFlow head:
``DiffLossConfig.process``), in one jitted function per window shape (``lax.fori_loop`` over rounds, ``lax.scan``
over the chain's steps).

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
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from magjax.core.errors import ConfigError
from magjax.kernels import rows_dense
from magjax.models.diffloss import cfg_forward, chain_weights, from_modulations_t
from magjax.models.diffusion import Diffusion
from magjax.models.flow import FlowSteps
from magjax.models.mar import MMAG
from magjax.models.masking import hidden_counts, hidden_counts_table, random_orders
from magjax.trained.model import GestureModel


@dataclasses.dataclass(frozen=True)
class StepMethod:
    """One way to step a per-token chain (``SamplerConfig.method``). ``processes``: the head training processes it
    samples (the first is the one to train a head for it); ``evaluations``: head evaluations a step; ``step(process,
    net, x [N, C], i, t [N], eps [N, C], scfg) -> x [N, C]``: one step on, with ``process`` a ``Diffusion`` or
    ``FlowSteps`` (``sampler_process``), ``net(x, i)`` the head's guided output at step index ``i`` (traced), ``t`` the
    step's time per row and ``eps`` its noise (a method reads what it needs). The torch twin's steps:
    ``magjax.torch_ref.sampling.STEP_METHODS``, the same names."""

    processes: tuple[str, ...]
    evaluations: int
    step: Callable


STEP_METHODS: dict[str, StepMethod] = {
    # MAR's, ancestral
    "ddpm": StepMethod(("ddpm",), 1, lambda d, net, x, i, t, eps, scfg: d.p_sample(net(x, i), x, t, eps, scfg.temperature, scfg.clip_x0)),
    # IDDPM's ddim_sample
    "ddim": StepMethod(("ddpm",), 1, lambda d, net, x, i, t, eps, scfg: d.ddim_sample(net(x, i), x, t, eps, scfg.eta, scfg.clip_x0)),
    # flow matching: the velocity integrated from t = 1 to 0, one evaluation a step (Euler) or two (Heun); on a
    # MeanFlow head Euler's step is x - u / N with u the average velocity over the step
    "euler": StepMethod(("flow", "meanflow"), 1, lambda f, net, x, i, t, eps, scfg: f.euler(net(x, i), x)),
    "heun": StepMethod(("flow",), 2, lambda f, net, x, i, t, eps, scfg:
                       f.heun(net(x, i), x, lambda xe: net(xe, jnp.maximum(i - 1, 0)), i == 0)),
}
#: the method a head's training process samples with by default
DEFAULT_METHOD = {"ddpm": "ddpm", "flow": "euler", "meanflow": "euler"}
PROCESS_NAMES = {"ddpm": "DDPM", "flow": "flow matching", "meanflow": "MeanFlow"}


def chain_method(model: GestureModel, scfg: SamplerConfig) -> str:
    """The step method ``scfg`` samples ``model``'s head with (``method`` None: the head's own); a method of the
    other process (DDPM's on a flow head, or the reverse) is a ``ConfigError`` naming the ones that fit."""
    process = model.cfg.diffloss.process
    method = scfg.method or DEFAULT_METHOD[process]
    if process not in STEP_METHODS[method].processes:
        fits = " or ".join(m for m, sm in STEP_METHODS.items() if process in sm.processes)
        few = " (the few-step settings, --preset fast among them, need a head trained with configs/mag_beat2.py:...,flow)" \
            if process == "ddpm" else ""
        raise ConfigError(f"--method {method}: this model's head is trained with {process} ({PROCESS_NAMES[process]}); "
                          f"sample it with --method {fits}{few}")
    return method


def _flag(default, flag: str, help: str, type=None, choices=None, minimum=None):
    """A ``SamplerConfig`` field with its command-line flag: ``magjax.commands.args`` builds the sampler flags
    from these (``type`` parses the flag's text; the value is stored as the field's type)."""
    return dataclasses.field(default=default, metadata={"flag": flag, "help": help, "type": type, "choices": choices,
                                                          "minimum": minimum})


@dataclasses.dataclass(frozen=True)
class SamplerConfig:
    """Attributes:
      num_iter: unmasking rounds per window.
      diffusion_steps: respacing of the 1000-step diffusion for sampling (MAR: "100").
      cfg: guidance scale (1 = none); cfg_schedule: "linear" (MAR) or "constant".
      temperature: scales the DDPM step noise (MAR's tau).
      method: a diffusion head's "ddpm" (ancestral, MAR) or "ddim" (IDDPM's ``ddim_sample``, ``eta`` 0 =
        deterministic; the respacing ``diffusion_steps`` is then the DDIM stride, "ddim50" or "50"); a flow head's
        "euler" or "heun" (``diffusion_steps`` equal steps from t = 1 to 0); None: the head's own (ddpm, euler).
      clip_x0: clamp the predicted x0 to [-clip_x0, clip_x0] at every step (0 = off, MAR's
        ``clip_denoised=False``). Tokens are latents divided by their training std, so 5 only cuts what is
        far outside the data; without it an undertrained model's first step (abar ~ 2e-9) explodes.
      phases: the rounds are run in at most this many phases (``sampler_phases``), each compiled with the
        slab and the encoder width its rounds need; 1 = every round at the largest (one compiled round,
        more work); None = as many as pay for their compile (up to ``MAX_PHASES``: 4 at paper size, 1 for
        the tiny models). The tokens do not depend on it (up to float rounding of the products).
      chain_kernel: the denoiser chains' products on magjax's CPU chain kernel (``magjax.kernels.rows_dense``,
        where it is available) or on XLA's (False); None: what the thread making the sampler has chosen
        (``rows_dense.chosen``). ``make_window_sampler`` resolves it (``rows_dense.resolve``) into a static
        argument of the compiled function (``Generator`` already when it makes a sampler, so the choice is part of
        its sampler cache's key); nothing is read from the thread while a program is traced.
    """

    num_iter: int = _flag(16, "--num-iter", "unmasking rounds per window", int, minimum=1)
    diffusion_steps: str = _flag("50", "--steps", "the head's steps per round (a diffusion head's respaced from 1000; "
                                 "a flow head's equal steps from noise)", int)
    cfg: float = _flag(1.0, "--cfg", "classifier-free guidance scale (1 = none)", float)
    cfg_schedule: str = "linear"
    temperature: float = _flag(1.0, "--temperature", "DDPM noise temperature (1)", float)
    method: str | None = _flag(None, "--method", "the head's sampler: ddpm or ddim for a diffusion head (ddim: --steps is the "
                               "DDIM stride), euler or heun for a flow head (default: the head's own, ddpm or euler)",
                               str, tuple(STEP_METHODS))
    eta: float = _flag(0.0, "--eta", "DDIM noise (0 = deterministic)", float)
    clip_x0: float = _flag(5.0, "--clip-x0", "clamp the predicted x0 (standardised latents) to +-this (5); 0 = off", float)
    phases: int | None = _flag(None, "--phases", "the rounds run in at most this many compiled phases, each with the slab "
                               "and encoder width its rounds need (1 = every round at the largest: one compile, more work; "
                               "default: as many as pay for their compile, 4 at paper size; the same motion either way)",
                               int, minimum=1)
    chain_kernel: bool | None = None

    def __post_init__(self):
        if self.method is not None and self.method not in STEP_METHODS:
            raise ValueError(f"unknown sampling method {self.method!r}: use {' or '.join(STEP_METHODS)}")
        if self.cfg_schedule not in ("linear", "constant"):
            raise ValueError(f"unknown cfg schedule {self.cfg_schedule!r}: use linear or constant")
        if self.num_iter < 1:
            raise ValueError(f"num_iter must be >= 1, got {self.num_iter}")
        if self.phases is not None and self.phases < 1:
            raise ValueError(f"phases must be >= 1, got {self.phases}")

    def describe(self) -> str:
        """The settings in the CLI's words, e.g. ``--num-iter 8 --steps 25 --method ddim`` (no ``--method``: the head's own)."""
        extra = ("" if self.method is None else f" --method {self.method}") + ("" if self.cfg == 1.0 else f" --cfg {self.cfg:g}")
        return f"--num-iter {self.num_iter} --steps {self.diffusion_steps}{extra}"


PRESETS = {
    "mar": SamplerConfig(),  # MAR's sampler: 16 rounds x DDPM 50
    # the fewest rounds and steps that keep the paper size live on 2 CPU cores: BENCHMARKS.md, "Live gestures" and
    # "Speed against quality" (its cost and quality beside the default's)
    "live": SamplerConfig(num_iter=6, diffusion_steps="10"),
    # a flow-matching head's fastest setting whose quality held against MAR's 16 x DDPM 50 on the tiny models
    # (BENCHMARKS.md, "The head's process"); a diffusion head refuses it in one line (train with mag_beat2.py:...,flow)
    "fast": SamplerConfig(num_iter=4, diffusion_steps="2", method="euler"),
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


def sampler_phases(model: GestureModel, scfg: SamplerConfig, length: int, n_seed: int, hinted: bool = False) -> tuple[Phase, ...]:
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
    cfg, head = model.cfg, model.cfg.diffloss
    enc = cfg.enc_depth * 12 * cfg.width ** 2
    evaluations = sampler_process(model, scfg).num_steps * STEP_METHODS[chain_method(model, scfg)].evaluations
    slot = evaluations * (5 * head.depth + 2) * head.width ** 2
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


def sampler_process(model: GestureModel, scfg: SamplerConfig) -> Diffusion | FlowSteps:
    """What the sampler steps through: a diffusion head's (respaced) diffusion, or a flow or MeanFlow head's
    ``FlowSteps`` (``scfg.diffusion_steps`` equal steps)."""
    process = model.cfg.diffloss.process
    if process in ("flow", "meanflow"):
        try:
            return FlowSteps(int(scfg.diffusion_steps), mean=process == "meanflow")
        except ValueError:
            raise ConfigError(f"--steps {scfg.diffusion_steps}: a flow head takes a number of steps (e.g. --steps 4)") from None
    return Diffusion.create(model.diffusion_steps, model.schedule, respacing=scfg.diffusion_steps,
                            learn_sigma=model.cfg.diffloss.learn_sigma)


class WindowState(NamedTuple):
    """What a window's rounds carry: ``tokens`` [B, L, C] (given, revealed so far, or 0) and ``hidden`` [B, L]
    bool (not yet revealed)."""

    tokens: jax.Array
    hidden: jax.Array


class WindowInputs(NamedTuple):
    """What every round of one window reads, made once per window (``WindowProgram.inputs``).

    seed_tokens [B, L, C]: the given tokens (and given channels of hidden ones); orders [B, L]: each row's
    positions by rank; counts [B, R + 1]: hidden tokens before each round; cond [B, L, D]: the fusion block's
    features; speaker [B]; channels [B, L, C] bool or None: given channels of hidden tokens; given_parts
    [B, L, P] bool or None: the parts a part-hints model is told are given; y_t [S, W]: the head's time
    embedding of every step; x_path: the head's x-path kernels (``chain_weights``)."""

    seed_tokens: jax.Array
    orders: jax.Array
    counts: jax.Array
    cond: jax.Array
    speaker: jax.Array
    channels: jax.Array | None
    given_parts: jax.Array | None
    y_t: jax.Array
    x_path: object


class WindowGiven(NamedTuple):
    """What a caller gives one window: ``low`` [B, L, Fl] (MFCC + onset / amplitude), ``hubert`` [B, L, Fh] or None,
    ``word_ids`` [B, L] int or None, ``speaker`` [B] int, ``seed_tokens`` [B, L, C] (the given tokens; the first
    ``n_seed`` unless ``known`` says otherwise, and the given channels of hidden ones)."""

    low: jax.Array
    hubert: jax.Array | None
    word_ids: jax.Array | None
    speaker: jax.Array
    seed_tokens: jax.Array


def _apply(model: GestureModel, params, *args, **kw):
    return model.module.apply({"params": params}, *args, **kw)


@dataclasses.dataclass(frozen=True)
class WindowProgram:
    """The sampler on one window, its static settings closed over (the model, ``scfg``, ``n_seed`` seed tokens,
    ``hinted``: known tokens anywhere; ``diffusion`` follows from them, and per window length the draws' slots per
    round and the phases). ``program(params, given, orders, noise, known, channels)`` traces under the caller's jit."""

    model: GestureModel
    scfg: SamplerConfig
    n_seed: int
    hinted: bool = False

    @functools.cached_property
    def diffusion(self) -> Diffusion | FlowSteps:
        """What the chains step through (``sampler_process``)."""
        return sampler_process(self.model, self.scfg)

    def __call__(self, params, given: WindowGiven, orders, noise, known=None, channels=None):
        """The window's tokens [B, L, C]: ``noise(round, i, shape)`` gives round ``round``'s x_T (``i = 0``) and the
        noise of diffusion step t (``i = t + 1``), each [B, K, C]. ``known`` [B, L] bool: the tokens of
        ``given.seed_tokens`` that are given (default the first ``n_seed``); each row's rounds reveal its other
        tokens on the cosine schedule of their count, in the order of ``orders`` [B, L] (given ones ranked last).
        ``channels`` [B, L, C] bool: channels of hidden tokens given in ``seed_tokens`` (part hints, training-free):
        every step of a chain writes them back, noised to the step's level (the step's own noise, which those
        channels would otherwise not use), and exactly at the last. The given tokens come back as they came.

        The rounds run phase by phase (``sampler_phases``), each a ``fori_loop`` of ``sample_round`` over a ``WindowState``."""
        b, l, _ = given.seed_tokens.shape
        if known is None:
            known = jnp.broadcast_to(jnp.arange(l)[None] < self.n_seed, (b, l))
        k_max = draw_slots(self.scfg, l - self.n_seed, self.hinted)  # the draws' layout: k_max slots per round
        w, state = self.inputs(params, given, orders, known, channels)
        for phase in sampler_phases(self.model, self.scfg, l, self.n_seed, self.hinted):
            round_ = functools.partial(self.sample_round, params, w, noise, k_max, phase)
            state = jax.lax.fori_loop(phase.start, phase.stop, round_, state)
        return state.tokens

    def inputs(self, params, given: WindowGiven, orders, known, channels) -> tuple[WindowInputs, WindowState]:
        """The window's ``WindowInputs`` and its first ``WindowState`` (hidden: every token not ``known``)."""
        model, seed_tokens = self.model, given.seed_tokens
        b, l, c = seed_tokens.shape
        counts = jnp.asarray(hidden_counts_table(self.scfg.num_iter, l))[l - jnp.sum(known, axis=1)]  # [B, R + 1]
        cond = _apply(model, params, given.low, given.hubert, given.word_ids, method=MMAG.condition)
        given_parts = None
        if channels is not None and model.cfg.part_hints:  # a part is given when all its channels are
            p = model.cfg.n_parts
            given_parts = jnp.all(channels.reshape(b, l, p, c // p), axis=-1)
        steps = jnp.arange(self.diffusion.num_steps)
        y_t = _apply(model, params, self.diffusion.model_timesteps(steps), self.diffusion.model_intervals(steps),
                     method=_head("time_embedding"))
        x_path = chain_weights(params["head"], self.scfg.chain_kernel is True)
        inputs = WindowInputs(seed_tokens, orders, counts, cond, given.speaker, channels, given_parts, y_t, x_path)
        hidden = ~known
        return inputs, WindowState(jnp.where(hidden[..., None], 0.0, seed_tokens), hidden)

    def transformer_pass(self, params, w: WindowInputs, state: WindowState, phase: Phase):
        """One round's transformer over the tokens (the encoder over the ``phase.seen`` highest ranks: every token
        visible in the phase's rounds): z [halves, B, L, D] (halves 2 with guidance: conditioned, then dropped)."""
        model, scfg = self.model, self.scfg
        b, l = state.hidden.shape
        encode = w.orders[:, l - phase.seen:]
        tokens, extra = state.tokens, {}
        if w.given_parts is not None:  # a part-hints model reads the given parts of hidden tokens
            tokens = jnp.where(w.channels & state.hidden[..., None], w.seed_tokens, state.tokens)
            extra = {"given": w.given_parts & state.hidden[..., None]}
        if scfg.cfg == 1.0:
            z = _apply(model, params, tokens, state.hidden, w.cond, w.speaker, jnp.zeros((b,), bool), encode, **extra)
            return z[None]
        two = lambda a: jnp.concatenate([a, a])
        z = _apply(model, params, two(tokens), two(state.hidden), two(w.cond), two(w.speaker),
                   jnp.concatenate([jnp.zeros((b,), bool), jnp.ones((b,), bool)]), two(encode), **{k: two(v) for k, v in extra.items()})
        return z.reshape(2, b, l, -1)

    def chain(self, params, w: WindowInputs, z_slab, pos, n_next, s, noise, k_max: int):
        """The denoiser chains of a round's slab: ``z_slab`` [halves, B, K, D] (the transformer's output at the revealed
        positions ``pos`` [B, K]) -> the revealed tokens [B * K, C], every step of ``diffusion`` from round ``s``'s x_T
        (``noise(s, 0, ...)``) with step t's noise ``noise(s, t + 1, ...)`` and the step of ``STEP_METHODS[scfg.method].step``.
        Given channels (``w.channels``) are written back at every step, noised to the step's level, exactly at the last."""
        model, scfg, diffusion = self.model, self.scfg, self.diffusion
        halves, b, k, _ = z_slab.shape
        l, c = w.orders.shape[1], model.cfg.token_dim
        n = b * k
        zr = z_slab.reshape(halves * n, -1)
        # guidance per row (a row's scale follows its own revealed share), one per slab token: [B * K, 1]
        scale = jnp.repeat(1.0 + (scfg.cfg - 1.0) * (l - n_next) / l, k)[:, None] if scfg.cfg_schedule == "linear" else scfg.cfg
        # everything of the head that does not depend on x, for all steps at once: the time + condition embedding
        # (as SimpleMLPAdaLN adds them) and its adaLN modulations, each [S, halves * B * K, .]
        y_c = _apply(model, params, zr, method=_head("condition_embedding"))
        mods = _apply(model, params, w.y_t[:, None] + y_c[None], method=_head("modulations"))
        if w.channels is not None:  # the slab tokens' given channels and their values [B * K, C]
            kept = jnp.take_along_axis(w.channels, pos[..., None], axis=1).reshape(n, c)
            x0_kept = jnp.take_along_axis(w.seed_tokens, pos[..., None], axis=1).reshape(n, c)
        take = STEP_METHODS[chain_method(model, scfg)].step

        def net(x, i):  # the head at step index i on the slab's rows x [N, C]: [N, C or 2C], guided
            mod = [m[i] for m in mods]
            if halves == 2:
                return cfg_forward(lambda xx, tt, cc: from_modulations_t(w.x_path, xx, mod), jnp.concatenate([x, x]), None, None,
                                   scale, c)[:n]
            return from_modulations_t(w.x_path, x, mod)

        def step(x, t_):
            t = jnp.full((n,), t_, jnp.int32)
            eps = noise(s, t_ + 1, (b, k_max, c))[:, :k].reshape(n, c)
            x_prev = take(diffusion, net, x, t_, t, eps, scfg)
            if w.channels is not None:
                level = jnp.where(t_ == 0, x0_kept, diffusion.q_sample(x0_kept, jnp.maximum(t - 1, 0), eps))
                x_prev = jnp.where(kept, level, x_prev)
            return x_prev, None

        x_T = noise(s, 0, (b, k_max, c))[:, :k].reshape(n, c)
        x, _ = jax.lax.scan(step, x_T, jnp.arange(diffusion.num_steps - 1, -1, -1))
        return x

    def sample_round(self, params, w: WindowInputs, noise, k_max: int, phase: Phase, s, state: WindowState) -> WindowState:
        """Round ``s`` of a window (in ``phase``): the transformer over what is known, the chains of the tokens it
        reveals, those tokens written into the state."""
        b, l = state.hidden.shape
        z = self.transformer_pass(params, w, state, phase)
        pos, valid, n_next = revealed(w, s, phase.slots, l)
        halves, k = z.shape[0], phase.slots
        z_slab = jnp.take_along_axis(z, jnp.broadcast_to(pos[None, :, :, None], (halves, b, k, 1)), axis=2)
        x = self.chain(params, w, z_slab, pos, n_next, s, noise, k_max)
        rows, target = jnp.arange(b)[:, None], jnp.where(valid, pos, l)  # out of range: dropped
        return WindowState(state.tokens.at[rows, target].set(x.reshape(b, k, -1), mode="drop"),
                           state.hidden.at[rows, target].set(False, mode="drop"))


def revealed(w: WindowInputs, s, slots: int, l: int):
    """The positions round ``s`` reveals, ranks ``counts[s + 1] .. counts[s] - 1`` of each row's order, in ``slots``
    slots: (positions [B, K], valid [B, K] (slots past a row's count are not written), hidden after the round [B])."""
    n_next = w.counts[:, s + 1]
    slot = jnp.arange(slots)
    pos = jnp.take_along_axis(w.orders, jnp.minimum(n_next[:, None] + slot[None], l - 1), axis=1)
    return pos, slot[None] < (w.counts[:, s] - n_next)[:, None], n_next


def _head(name: str):
    """``method=`` for ``MMAG.apply`` calling the diffusion head's ``name``."""
    return lambda module, *args: getattr(module.head, name)(*args)


def _row_keys(keys):
    """Per-row keys [B] -> (order keys [B], loop keys [B]): each row draws from its own key, so a row's
    draws do not depend on the batch it rides in."""
    split = jax.vmap(jax.random.split)(keys)
    return split[:, 0], split[:, 1]


def rows_noise(k_loops):
    """``noise(round, i, (B, K, C))``: row b's [K, C] from its loop key, folded with the round and i."""
    return lambda s, i, shape: jax.vmap(lambda kl: jax.random.normal(jax.random.fold_in(jax.random.fold_in(kl, s), i), shape[1:]))(k_loops)


def _rows_orders(k_orders, l: int, n_seed: int, known=None):
    if known is None:
        return jax.vmap(lambda ko: random_orders(ko, 1, l, n_seed)[0])(k_orders)
    return jax.vmap(lambda ko, kn: random_orders(ko, 1, l, known=kn[None])[0])(k_orders, known)


def make_window_sampler(model: GestureModel, scfg: SamplerConfig, n_seed: int, hinted: bool = False):
    """``sample(params, low [B,L,Fl], hubert, word_ids, speaker [B], seed_tokens [B,L,C], keys [B]) -> [B, L, C]``
    (jitted; compiled once per batch/window shape). Row b's draws come from ``keys[b]`` alone, so its tokens
    are what it gets sampled alone with that key (up to float rounding of the batched products).

    ``hinted``: ``sample(..., keys, known [B, L] bool, channels [B, L, C] bool or None)``, the tokens of
    ``seed_tokens`` given anywhere in the window (the first ``n_seed`` among them) and the given channels of
    the others (``_window``): one compiled program for every known set (two with ``channels``). A row whose
    known set is its first ``n_seed`` gets the tokens of the plain sampler (up to float rounding).

    The function is shared, in this process, by every model of the same static signature (config, Linen module,
    diffusion steps and schedule): the sampler reads nothing else of the model, and its params are an argument, so a
    run loaded again (another ``Generator``, test or request) traces and compiles nothing again."""
    chain_method(model, scfg), sampler_process(model, scfg)  # settings this head cannot sample with: one line, now
    scfg = dataclasses.replace(scfg, chain_kernel=rows_dense.resolve(scfg.chain_kernel))  # static: closed over below
    return _window_sampler(model.cfg, model.module, model.diffusion_steps, model.schedule, scfg, n_seed, hinted)


@functools.lru_cache(maxsize=64)  # a few settings per run; a long-lived server's entries hold no params
def _window_sampler(cfg, module: MMAG, diffusion_steps: int, schedule: str, scfg: SamplerConfig, n_seed: int, hinted: bool):
    model = GestureModel(cfg, None, None, None, None, n_seed, diffusion_steps, schedule, module=module)  # the static part
    if not hinted:
        program = WindowProgram(model, scfg, n_seed)

        @jax.jit
        def sample(params, low, hubert, word_ids, speaker, seed_tokens, keys):
            k_orders, k_loops = _row_keys(keys)
            orders = _rows_orders(k_orders, seed_tokens.shape[1], n_seed)
            return program(params, WindowGiven(low, hubert, word_ids, speaker, seed_tokens), orders, rows_noise(k_loops))

        return sample

    program = WindowProgram(model, scfg, n_seed, hinted=True)

    @jax.jit
    def sample_hinted(params, low, hubert, word_ids, speaker, seed_tokens, keys, known, channels=None):
        k_orders, k_loops = _row_keys(keys)
        orders = _rows_orders(k_orders, seed_tokens.shape[1], n_seed, known)
        return program(params, WindowGiven(low, hubert, word_ids, speaker, seed_tokens), orders, rows_noise(k_loops), known, channels)

    return sample_hinted


def window_draws(model: GestureModel, scfg: SamplerConfig, n_seed: int, keys, known=None) -> dict:
    """Every draw ``make_window_sampler``'s function makes from ``keys`` [B] (one key per row), as arrays:
    ``orders`` [B, L] (each row's positions by rank; hidden tokens are revealed from the highest rank down),
    ``x_T`` [R, B, K, C] and ``noise`` [R, S, B, K, C] (``noise[r, t]`` for diffusion step t of round r).
    ``known`` [B, L]: the hinted sampler's draws for that known set."""
    l, c = model.cfg.length, model.cfg.token_dim
    k = draw_slots(scfg, l - n_seed, known is not None)
    k_orders, k_loops = _row_keys(keys)
    noise = rows_noise(k_loops)
    b = len(keys)
    steps = sampler_process(model, scfg).num_steps
    x_T = jnp.stack([noise(s, 0, (b, k, c)) for s in range(scfg.num_iter)])
    eps = jnp.stack([jnp.stack([noise(s, t + 1, (b, k, c)) for t in range(steps)]) for s in range(scfg.num_iter)])
    known = None if known is None else jnp.asarray(known, bool)
    return {"orders": _rows_orders(k_orders, l, n_seed, known), "x_T": x_T, "noise": eps}


def sample_with_draws(model: GestureModel, scfg: SamplerConfig, n_seed: int, params, low, hubert, word_ids, speaker, seed_tokens, draws,
                      known=None, channels=None) -> jax.Array:
    """The window sampler on explicit draws (``window_draws``'s layout): equal to the jitted sampler with the
    keys the draws came from (the hinted one with ``known``)."""
    x_T, eps = draws["x_T"], draws["noise"]
    noise = lambda s, i, shape: jnp.where(i == 0, x_T[s], eps[s, jnp.maximum(i - 1, 0)])
    known = None if known is None else jnp.asarray(known, bool)
    channels = None if channels is None else jnp.asarray(channels, bool)
    program = WindowProgram(model, scfg, n_seed, hinted=known is not None)
    return program(params, WindowGiven(low, hubert, word_ids, speaker, seed_tokens), draws["orders"], noise, known, channels)
