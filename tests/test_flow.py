"""The flow-matching and MeanFlow heads (``DiffLossConfig.process = "flow" | "meanflow"``): the straight path and
its steps, MeanFlow's times and target, tiny stage 2s of each that train, generate (Euler and Heun; MeanFlow in one
and two steps), stream and keep hints, and the one line a wrong method gets."""

import importlib.util
import json

import numpy as np
import pytest
import soundfile

from magjax.core.errors import ConfigError
from magjax.generation.sampling import SamplerConfig

EULER2 = SamplerConfig(num_iter=3, diffusion_steps="2")  # the head's own method: Euler
HEUN2 = SamplerConfig(num_iter=3, diffusion_steps="2", method="heun")


def test_the_true_velocity_takes_noise_to_the_token_in_any_number_of_steps():
    """On the straight path the velocity is constant (noise - x0): Euler and Heun from t = 1 land on the token
    whatever N, and each step index starts where the path is at (i + 1) / N."""
    import jax.numpy as jnp

    from magjax.models.flow import FlowSteps, interpolate

    rng = np.random.default_rng(0)
    x0, noise = rng.normal(size=(5, 3)).astype(np.float32), rng.normal(size=(5, 3)).astype(np.float32)
    v = jnp.asarray(noise - x0)
    for n in (1, 2, 5):
        grid = FlowSteps(n)
        x, y = jnp.asarray(noise), jnp.asarray(noise)
        for i in range(n - 1, -1, -1):
            np.testing.assert_allclose(x, grid.q_sample(x0, np.full(5, i), noise), atol=1e-6)
            x = grid.euler(v, x)
            y = grid.heun(v, y, lambda _: v, i == 0)
        np.testing.assert_allclose(x, x0, atol=1e-5)
        np.testing.assert_allclose(y, x0, atol=1e-5)
    np.testing.assert_allclose(interpolate(jnp.asarray(x0), jnp.full(5, 0.25), jnp.asarray(noise)), 0.75 * x0 + 0.25 * noise, atol=1e-6)
    np.testing.assert_allclose(FlowSteps(4).model_timesteps(np.arange(4)), [250, 500, 750, 1000])


def test_meanflow_times_and_target():
    """r <= t always, r < t on about a quarter of the rows; on the straight path the true average velocity is v
    itself (constant along the path, du/dt = 0), so its loss is zero, and a head off by d loses d^2 / (d^2 + c)."""
    import jax
    import jax.numpy as jnp

    from magjax.models.flow import ADAPTIVE_C, MEANFLOW_RATIO, meanflow_loss, meanflow_times

    t, r = meanflow_times(jax.random.key(0), 20000)
    assert bool(jnp.all(r <= t)) and abs(float(jnp.mean(r < t)) - MEANFLOW_RATIO) < 0.02
    rng = np.random.default_rng(1)
    x0, noise = rng.normal(size=(4, 3)).astype(np.float32), rng.normal(size=(4, 3)).astype(np.float32)
    v, zero = jnp.asarray(noise - x0), jnp.zeros((4, 3))
    tt, rr = jnp.full(4, 0.8), jnp.full(4, 0.3)
    np.testing.assert_allclose(meanflow_loss(v, zero, x0, noise, tt, rr), 0, atol=1e-6)
    off = meanflow_loss(v + 0.1, zero, x0, noise, tt, rr)  # 3 channels off by 0.1: err 0.03
    np.testing.assert_allclose(off, 0.03 / (0.03 + ADAPTIVE_C), rtol=1e-5)
    # the target subtracts (t - r) du/dt: a head whose u is v + (t - r) g with du/dt = g is on target
    g = jnp.asarray(rng.normal(size=(4, 3)).astype(np.float32))
    np.testing.assert_allclose(meanflow_loss(v - 0.5 * g, g, x0, noise, tt, rr), 0, atol=1e-6)


def test_a_flow_head_must_not_learn_a_variance():
    from magjax.core.config import to_dataclass
    from magjax.models.configs import DiffLossConfig

    with pytest.raises(ConfigError, match="set diffloss.learn_sigma=False"):
        to_dataclass(DiffLossConfig, {"process": "flow", "learn_sigma": True})
    with pytest.raises(ConfigError, match="use ddpm or flow or meanflow"):
        to_dataclass(DiffLossConfig, {"process": "consistency"})
    with pytest.raises(ConfigError, match="'meanflow' predicts a velocity"):
        to_dataclass(DiffLossConfig, {"process": "meanflow", "learn_sigma": True})


def _train(stage2, process: str):
    """A tiny stage 2 with the ``process`` head on the shared stage 1 and cache (``mag,tiny,<process>``), 120 steps."""
    from magjax.cli import main

    work = stage2 / f"mmag_{process}"
    if not (work / "checkpoints").exists():
        assert main(["train", "mmag", "--config", f"configs/mag_beat2.py:mag,tiny,{process}", "--data", str(stage2 / "cache"),
                     "--vae", str(stage2 / "vae"), "--workdir", str(work), "--config.train.steps=120",
                     "--config.optim.total_steps=120", "--config.train.eval_every=0", "--config.train.log_every=10",
                     "--no-progress", "--devices", "1",
                     f"--config.use_hubert={importlib.util.find_spec('transformers') is not None}"]) == 0  # as stage2's run
    return work


@pytest.fixture(scope="module")
def flow_run(stage2):
    return _train(stage2, "flow")


@pytest.fixture(scope="module")
def meanflow_run(stage2):
    return _train(stage2, "meanflow")


def _losses(run, key: str = "diffusion"):
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    return [r[key] for r in rows if key in r]


@pytest.fixture(scope="module")
def audio(tiny_corpus):
    return soundfile.read(tiny_corpus / "wave16k" / "1_alpha_0_3_3.wav", dtype="float32")[0][: 16000 * 6]


@pytest.mark.slow  # trains a tiny flow stage 2 (about a minute on 2 cores)
def test_the_flow_head_trains_and_its_loss_falls(flow_run):
    losses = _losses(flow_run)
    assert len(losses) >= 10 and np.mean(losses[-3:]) < 0.7 * np.mean(losses[:2]), losses


@pytest.mark.slow  # trains a tiny flow stage 2 (about a minute on 2 cores)
def test_a_flow_model_generates_with_euler_and_heun_streams_and_keeps_hints(flow_run, audio, tiny_corpus):
    from magjax.core.parts import PARTS
    from magjax.generation.generator import Generator
    from magjax.generation.hints import make_hint
    from magjax.generation.stream import Frames, GestureStream
    from magjax.readers.beat2 import load_motion

    gen = Generator.load(str(flow_run))
    assert gen.model.cfg.diffloss.process == "flow"
    euler = gen.generate(audio, speaker=1, seed=3, sampler=EULER2)
    assert euler.num_frames == 180 and np.isfinite(euler.poses).all()
    np.testing.assert_array_equal(gen.generate(audio, speaker=1, seed=3, sampler=EULER2).poses, euler.poses)  # a seed is a motion
    from magjax.generation.sampling import PRESETS

    fast = gen.generate(audio, speaker=1, seed=3, sampler=PRESETS["fast"])  # --preset fast: 4 rounds x Euler 2
    assert fast.num_frames == 180 and np.isfinite(fast.poses).all()
    heun = gen.generate(audio, speaker=1, seed=3, sampler=HEUN2)
    assert np.isfinite(heun.poses).all() and np.abs(heun.poses - euler.poses).max() > 1e-3  # another integrator, another motion
    # live: the stream gives the offline motion on the offline feature grid
    st = GestureStream(gen, speaker=1, sampler=EULER2, seed=3, live=None)  # the offline grid: offline's motion
    got = []
    for i in range(0, len(audio), 4000):
        st.push(audio[i: i + 4000])
        got.append(st.pull())
    st.finish()
    got.append(st.pull())
    np.testing.assert_allclose(Frames.concat(got).poses, euler.poses, atol=1e-4)
    # a part hint keeps the hands exactly and generates the rest
    motion = load_motion(tiny_corpus / "smplxflame_30" / "1_alpha_0_3_3.npz")
    take = type(motion)(motion.poses[:180], motion.trans[:180], motion.betas, motion.expressions[:180], motion.fps)
    out = gen.generate(audio, speaker=1, seed=3, sampler=HEUN2, hint=make_hint(gen, take, 180, parts=("hands",)))
    cols = (3 * np.asarray(PARTS["hands"].joints)[:, None] + np.arange(3)).ravel()
    np.testing.assert_array_equal(out.poses[:, cols], take.poses[:, cols])
    assert np.abs(out.poses[:, 3:66] - take.poses[:, 3:66]).max() > 1e-2  # the body generated


@pytest.mark.slow  # trains a tiny flow stage 2 (about a minute on 2 cores)
def test_a_diffusion_method_on_a_flow_head_is_one_line(flow_run, tiny_corpus, tmp_path, capsys):
    from magjax.cli import main

    wav = tiny_corpus / "wave16k" / "1_alpha_0_3_3.wav"
    out = tmp_path / "m.npz"
    assert main(["generate", "--checkpoint", str(flow_run), "--audio", str(wav), "--out", str(out), "--method", "ddpm"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["magjax: error: --method ddpm: this model's head is trained with flow (flow matching); "
                   "sample it with --method euler or heun"], err
    assert not out.exists()


def test_the_fast_preset_on_a_diffusion_head_is_one_line(stage2, tiny_corpus, tmp_path, capsys):
    from magjax.cli import main

    wav = tiny_corpus / "wave16k" / "1_alpha_0_3_3.wav"
    out = tmp_path / "m.npz"
    assert main(["generate", "--checkpoint", str(stage2 / "mmag"), "--audio", str(wav), "--out", str(out), "--preset", "fast"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1:] == ["magjax: error: --method euler: this model's head is trained with ddpm (DDPM); sample it with --method "
                        "ddpm or ddim (the few-step settings, --preset fast among them, need a head trained with "
                        "configs/mag_beat2.py:...,flow)"], err
    assert not out.exists()


@pytest.mark.slow  # trains a tiny MeanFlow stage 2 (about a minute on 2 cores)
def test_a_meanflow_model_trains_and_generates_in_one_and_two_steps(meanflow_run, audio, tiny_corpus):
    from magjax.core.parts import PARTS
    from magjax.generation.generator import Generator
    from magjax.generation.hints import make_hint
    from magjax.readers.beat2 import load_motion

    losses = _losses(meanflow_run, "velocity_mse")  # the unweighted error (the adaptively weighted loss stays ~1)
    assert len(losses) >= 10 and np.mean(losses[-3:]) < 0.7 * np.mean(losses[:2]), losses
    gen = Generator.load(str(meanflow_run))
    assert gen.model.cfg.diffloss.process == "meanflow"
    one = gen.generate(audio, speaker=1, seed=3, sampler=SamplerConfig(num_iter=3, diffusion_steps="1"))
    two = gen.generate(audio, speaker=1, seed=3, sampler=SamplerConfig(num_iter=3, diffusion_steps="2"))
    assert np.isfinite(one.poses).all() and np.isfinite(two.poses).all() and np.abs(one.poses - two.poses).max() > 1e-3
    with pytest.raises(ConfigError, match="trained with meanflow .MeanFlow.; sample it with --method euler"):
        gen.generate(audio, speaker=1, sampler=SamplerConfig(diffusion_steps="2", method="heun"))
    motion = load_motion(tiny_corpus / "smplxflame_30" / "1_alpha_0_3_3.npz")
    take = type(motion)(motion.poses[:180], motion.trans[:180], motion.betas, motion.expressions[:180], motion.fps)
    out = gen.generate(audio, speaker=1, seed=3, sampler=SamplerConfig(num_iter=3, diffusion_steps="1"),
                       hint=make_hint(gen, take, 180, parts=("hands",)))
    cols = (3 * np.asarray(PARTS["hands"].joints)[:, None] + np.arange(3)).ravel()
    np.testing.assert_array_equal(out.poses[:, cols], take.poses[:, cols])
