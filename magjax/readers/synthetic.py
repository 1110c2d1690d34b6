"""A synthetic BEAT2-format corpus: speech-like audio, word TextGrids and motion that follows them.

This is **not BEAT2**. It exists so that every stage of magjax (preparation, both training stages,
generation, evaluation, rendering) runs for real on a fresh machine with nothing downloaded, and so
that tests can check that models learn what the audio tells them.

What is in it (deterministic for a seed):

* audio, 16 kHz mono: phrases of words over a small vocabulary spoken legato, each word 1-3 voiced
  syllables with a harmonic source on a per-speaker pitch and vowel formants; the stressed syllable of
  the phrase's first word and of ~60% of the others carries a pitch accent (at least 0.4 s apart): a
  sharp, loud attack with a consonant burst and a pitch rise, while other syllables fade in softly — so
  an onset detector finds the accents and phrase starts (~2 per second), as in read speech, not every
  syllable; pauses of 0.5-1.4 s between phrases, per-phrase loudness;
* TextGrids: the word tier (MFA-style, silences as empty intervals);
* motion, SMPL-X at 30 fps: beat gestures — during a phrase the hands move on loops whose lowest and
  slowest point falls on each accent (so the velocity minima that BC counts as beats are the accents)
  with an amplitude that grows with loudness, one hand leading and the other following; head nods and
  torso on the same beat; hands that open on strokes and relax in pauses, relaxed arms in pauses, spine
  and lower-body sway, weight shifts with small root translation and an occasional step (so foot
  contact varies), jaw opening with the syllable envelope, small smooth noise everywhere;
* a face, BEAT2's 100 expression coefficients (``_synth_face``): the mouth opening with the syllable
  envelope and shaped by each vowel, brows raised on the accents, a smile per phrase, blinks. Each speaker
  has its own style: pitch, tempo, gesture size, handedness, beat timing (lag) and sharpness, hand
  shape, sway, body shape.

Onsets fall on pitch accents and phrase starts (~2 per second), and the hands move on loops whose
slowest point is the accent: BC then separates the ground truth's own audio from shuffled audio (0.713
vs 0.639 on the default corpus), which it cannot when every syllable has an onset
(docs/stage2_conditioning.md, section 1).

Because the beats are placed by the audio, a model that listens beats one that ignores the audio.
"""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np
import scipy.ndimage
import scipy.signal

from magjax.core.conventions import FPS
from magjax.core.errors import DataError
from magjax.readers import beat2
from magjax.readers.audio import write_audio
from magjax.readers.configs import SPEAKER_NAMES, SyntheticConfig
from magjax.readers.speakers import Speaker, SpeakerSet, emage_speaker_index
from magjax.readers.textgrid import WordInterval, write_word_intervals

CORPUS_VERSION = 3  # bump when the generator changes what it writes for a seed (figures name the version)
SPEAKER_IDS = (1, 2, 3, 4, 5, 6, 7, 9, 10, 11)  # BEAT2 ids, so EMAGE's 25-speaker mapping applies

# (word, syllables, stressed syllable)
VOCABULARY = (
    ("the", 1, 0), ("a", 1, 0), ("and", 1, 0), ("to", 1, 0), ("of", 1, 0), ("I", 1, 0), ("you", 1, 0),
    ("we", 1, 0), ("it", 1, 0), ("is", 1, 0), ("that", 1, 0), ("this", 1, 0), ("big", 1, 0),
    ("small", 1, 0), ("up", 1, 0), ("down", 1, 0), ("here", 1, 0), ("there", 1, 0), ("now", 1, 0),
    ("think", 1, 0), ("know", 1, 0), ("really", 2, 0), ("very", 2, 0), ("people", 2, 0),
    ("maybe", 2, 0), ("never", 2, 0), ("always", 2, 0), ("today", 2, 1), ("about", 2, 1),
    ("because", 2, 1), ("become", 2, 1), ("morning", 2, 0), ("little", 2, 0), ("problem", 2, 0),
    ("answer", 2, 0), ("question", 2, 0), ("family", 3, 0), ("important", 3, 1), ("everything", 3, 0),
    ("together", 3, 1), ("remember", 3, 1), ("beautiful", 3, 0), ("understand", 3, 2),
    ("yesterday", 3, 0), ("computer", 3, 1), ("different", 3, 0), ("amazing", 3, 1), ("tomorrow", 3, 1),
)
VOWEL_FORMANTS = ((730, 1090), (270, 2290), (530, 1840), (300, 870), (640, 1190), (490, 1350))




@dataclasses.dataclass(frozen=True)
class _Style:
    f0: float
    tempo: float
    gesture: float
    p_left: float
    p_both: float
    arm_down: float
    elbow: float
    lag: float
    sharpness: float
    curl: float
    sway: float
    sway_hz: float
    direction: np.ndarray  # [4] mean stroke direction: shoulder raise, shoulder forward, elbow flex, wrist
    betas: np.ndarray


def _style(rng) -> _Style:
    betas = np.zeros(300, np.float32)
    betas[:10] = rng.normal(scale=0.7, size=10)
    return _Style(
        f0=rng.uniform(95, 220), tempo=rng.uniform(0.8, 1.25), gesture=rng.uniform(0.3, 0.65),
        p_left=rng.uniform(0.2, 0.8), p_both=rng.uniform(0.15, 0.45), arm_down=rng.uniform(1.05, 1.3),
        elbow=rng.uniform(0.3, 0.7), lag=rng.uniform(-0.1, 0.05), sharpness=rng.uniform(0.4, 0.6),
        curl=rng.uniform(0.2, 0.6), sway=rng.uniform(0.02, 0.06), sway_hz=rng.uniform(0.15, 0.35),
        direction=np.abs(rng.normal(size=4)) + np.asarray([0.8, 0.6, 0.6, 0.2]), betas=betas,
    )


@dataclasses.dataclass(frozen=True)
class _Syllable:
    start: float
    dur: float
    stressed: bool
    accent: bool  # a pitch accent: sharp, loud attack (the audio's onsets) and a gesture stroke
    loud: float
    vowel: int
    phrase_pos: float  # 0..1 position in the phrase (pitch declination)


def _plan_speech(rng, style: _Style, duration: float):
    """Words and syllables filling [0, duration).

    Phrases of 3-8 words spoken legato (short gaps); the stressed syllable of the phrase's first word and
    of about 60% of the other words carries a pitch accent (at least 0.4 s apart: about 1.5-2 per second
    of speech, as in read speech); phrases are separated by pauses of 0.5-1.4 s.
    """
    syllables, words = [], []
    t = rng.uniform(0.3, 0.6)
    while True:
        n_words = int(rng.integers(3, 9))
        plan = [VOCABULARY[int(rng.integers(len(VOCABULARY)))] for _ in range(n_words)]
        durs = [[rng.uniform(0.13, 0.22) * style.tempo * (1.35 if k == stress else 1.0) for k in range(n)] for _, n, stress in plan]
        gaps = rng.uniform(0.0, 0.04, size=n_words)
        length = sum(map(sum, durs)) + gaps.sum()
        if t + length > duration - 0.3:
            break
        gain = rng.uniform(0.6, 1.0)
        accents = rng.uniform(size=n_words) < 0.6
        accents[0] = True
        pos, total = 0.0, sum(map(len, durs))
        last_accent = -1.0
        for (word, _n, stress), wd, gap, acc in zip(plan, durs, gaps, accents, strict=True):
            w0 = t
            for k, d in enumerate(wd):
                accent = bool(acc) and k == stress and t - last_accent > 0.4  # accents >= 0.4 s apart
                last_accent = t if accent else last_accent
                loud = gain * (1.0 if accent else 0.4 if k == stress else 0.3)
                syllables.append(_Syllable(t, d, k == stress, accent, loud, int(rng.integers(6)), pos / total))
                pos += 1
                t += d
            words.append(WordInterval(round(w0, 4), round(t, 4), word))
            t += gap
        t += rng.uniform(0.5, 1.4)
    return syllables, words


def _resonator(freq, sr, bandwidth=120.0):
    r = np.exp(-np.pi * bandwidth / sr)
    theta = 2 * np.pi * freq / sr
    return [1 - r], [1.0, -2 * r * np.cos(theta), r * r]


def _synth_audio(rng, style: _Style, syllables, n_samples: int, sr: int) -> np.ndarray:
    out = np.zeros(n_samples, np.float64)
    for s in syllables:
        n = int(s.dur * sr)
        i0 = int(s.start * sr)
        if i0 + n > n_samples:
            break
        tt = np.arange(n) / sr
        accent = 1.0 + (0.18 if s.accent else 0.04 if s.stressed else 0.0) * np.sin(np.pi * tt / s.dur)
        f0 = style.f0 * (1.1 - 0.2 * s.phrase_pos) * accent
        phase = 2 * np.pi * np.cumsum(f0) / sr
        src = sum(np.sin(h * phase) / h for h in range(1, 13))
        f1, f2 = VOWEL_FORMANTS[s.vowel]
        voiced = scipy.signal.lfilter(*_resonator(f1, sr), src) + 0.6 * scipy.signal.lfilter(*_resonator(f2, sr), src)
        # accents start sharply with a consonant burst; other syllables fade in and out (legato), so
        # that the onsets an onset detector finds are the accents and the phrase starts
        env = np.ones(n)
        att, rel = int((0.005 if s.accent else 0.08) * sr), int(0.05 * sr)
        env[:att] = 0.5 - 0.5 * np.cos(np.pi * np.arange(att) / att)
        env[-rel:] *= 0.5 + 0.5 * np.cos(np.pi * np.arange(rel) / rel)
        burst = np.zeros(n)
        if s.accent:
            nb = int(0.025 * sr)
            burst[:nb] = np.diff(rng.normal(size=nb + 1)) * np.hanning(nb) * 0.35
        out[i0 : i0 + n] += s.loud * (voiced * env / (np.abs(voiced).max() + 1e-9) + burst)
    out += rng.normal(scale=0.002, size=n_samples)
    return (0.8 * out / max(np.abs(out).max(), 1e-9)).astype(np.float32)


def _smooth_noise(rng, shape, sigma_frames, scale):
    noise = scipy.ndimage.gaussian_filter1d(rng.normal(size=shape), sigma_frames, axis=0, mode="wrap")
    return scale * noise / (noise.std() + 1e-9)


def _beat_loops(rng, style: _Style, syllables, t):
    """Beat gestures: during a phrase each hand moves on a loop whose lowest and slowest point falls on
    every pitch accent (shifted by the speaker's ``lag``): the hand comes down onto the accent, slows to
    ``1 - sharpness`` of its mean speed there, and rises again towards the next accent. So the velocity
    minima that BC counts as motion beats are the accents, while the hand keeps moving between them; it
    eases in during the half period before a phrase's first accent's preparation (one period early) and
    out after its last. The amplitude
    follows the accent's loudness; one hand (or both) leads per phrase, the other follows at 30%.

    Returns stroke [T, 2 hands, 4 channels: raise, forward, elbow flex, wrist] and nod [T, 2: nod, turn].
    """
    n = len(t)
    stroke, nod = np.zeros((n, 2, 4)), np.zeros((n, 2))
    accents = [s for s in syllables if s.accent]
    phrases, cur = [], []
    for s in accents:
        if cur and s.start - cur[-1].start > 1.2:
            phrases.append(cur)
            cur = []
        cur.append(s)
    if cur:
        phrases.append(cur)
    for phrase in phrases:
        times = np.asarray([s.start + style.lag for s in phrase])
        amps = np.asarray([style.gesture * s.loud * rng.uniform(0.7, 1.3) for s in phrase])
        period = float(np.median(np.diff(times))) if len(times) > 1 else 0.6
        knots = np.concatenate([[times[0] - period], times, [times[-1] + period]])
        lo, hi = int(max(knots[0], 0) * FPS), min(int(knots[-1] * FPS) + 1, n)
        tt = t[lo:hi]
        k = np.clip(np.searchsorted(knots, tt, side="right") - 1, 0, len(knots) - 2)
        u = (tt - knots[k]) / (knots[k + 1] - knots[k])
        phi = 2 * np.pi * (u - style.sharpness * np.sin(2 * np.pi * u) / (2 * np.pi))  # slowest at u = 0
        amp = np.interp(tt, times, amps)
        ease = np.clip((tt - knots[0]) / (0.5 * period), 0, 1) * np.clip((knots[-1] - tt) / (0.6 * period), 0, 1)
        env = amp * (0.5 - 0.5 * np.cos(np.pi * ease))
        # a near-circular loop in (shoulder raise, shoulder forward) and (elbow flex, wrist), so that the
        # speed is slowest only at u = 0 (a 1-D swing would also stop at the top)
        loop = np.stack([0.5 - 0.5 * np.cos(phi), 0.5 + 0.5 * np.sin(phi), 0.5 - 0.5 * np.cos(phi), 0.5 * np.sin(phi)], -1)
        d = style.direction * rng.uniform(0.8, 1.2, size=4)
        direction = np.asarray([(d[0] + d[1]) / 2, (d[0] + d[1]) / 2, (d[2] + d[3]) / 4, (d[2] + d[3]) / 4])
        r = rng.uniform()
        lead = (0, 1) if r < style.p_both else (0,) if r < style.p_both + (1 - style.p_both) * style.p_left else (1,)
        for h in (0, 1):
            stroke[lo:hi, h] += (1.0 if h in lead else 0.3) * env[:, None] * loop * direction[None]
        nod[lo:hi, 0] += 0.06 * env / style.gesture * (0.5 - 0.5 * np.cos(phi))
        nod[lo:hi, 1] += 0.03 * env / style.gesture * np.sin(phi)
    return stroke, nod


def _synth_motion(rng, style: _Style, syllables, n_frames: int, fps: int):
    t = np.arange(n_frames) / fps
    aa = np.zeros((n_frames, 55, 3))
    # speech activity (1 inside phrases), smoothed
    active = np.zeros(n_frames)
    for s in syllables:
        active[int(s.start * fps) : int((s.start + s.dur) * fps) + 1] = 1.0
    active = scipy.ndimage.gaussian_filter1d(scipy.ndimage.maximum_filter1d(active, int(0.4 * fps)), 0.25 * fps)
    stroke, nod = _beat_loops(rng, style, syllables, t)
    relax = 1.0 - active
    raise_, fwd, flex, wrist = (stroke[..., k] for k in range(4))  # each [T, 2] (left, right)
    # arms (left = +x side): shoulder z lowers the arm, y brings it forward; elbow y flexes forward
    aa[:, 16, 2] = -style.arm_down + raise_[:, 0] - 0.05 * active
    aa[:, 17, 2] = style.arm_down - raise_[:, 1] + 0.05 * active
    aa[:, 16, 1] = -(0.15 * active + fwd[:, 0])
    aa[:, 17, 1] = 0.15 * active + fwd[:, 1]
    aa[:, 18, 1] = -(style.elbow + 0.4 * active + flex[:, 0] - 0.2 * relax)
    aa[:, 19, 1] = style.elbow + 0.4 * active + flex[:, 1] - 0.2 * relax
    aa[:, 20, 0] = 0.3 * wrist[:, 0]
    aa[:, 21, 0] = -0.3 * wrist[:, 1]
    aa[:, 13, 2] = 0.12 * raise_[:, 0]
    aa[:, 14, 2] = -0.12 * raise_[:, 1]
    # spine, neck, head
    for j in (3, 6, 9):
        aa[:, j, 0] = 0.04 * active + 0.15 * nod[:, 0]
        aa[:, j, 1] = 0.08 * (raise_[:, 0] - raise_[:, 1]) + 0.15 * nod[:, 1]
    aa[:, 12, 0] = 0.5 * nod[:, 0]
    aa[:, 12, 1] = 0.5 * nod[:, 1]
    aa[:, 15, 0] = nod[:, 0] + 0.03 * active
    aa[:, 15, 1] = nod[:, 1]
    # jaw opens with the syllable envelope
    for s in syllables:
        i0, i1 = int(s.start * fps), int((s.start + s.dur) * fps) + 1
        env = np.sin(np.linspace(0, np.pi, max(i1 - i0, 1)))[: max(0, min(i1, n_frames) - i0)]  # a syllable may outlast the motion
        aa[i0 : i0 + len(env), 22, 0] += 0.12 * s.loud * env
    # hands: fingers curl in pauses, open on strokes
    for h, (first, sign) in enumerate(((25, -1.0), (40, 1.0))):
        curl = style.curl + 0.25 * relax - 0.8 * np.clip(raise_[:, h], 0, None) + _smooth_noise(rng, n_frames, fps, 0.05)
        for f in range(5):
            for k in range(3):
                j = first + 3 * f + k
                if f == 4:  # thumb
                    aa[:, j, 1] = sign * 0.4 * curl * (0.5 + 0.25 * k)
                else:
                    aa[:, j, 2] = sign * curl * (0.9 + 0.2 * k) * (1.0 + 0.1 * f)
    # lower body: sway, weight shifts, slightly bent knees
    phase = rng.uniform(0, 2 * np.pi)
    sway = style.sway * np.sin(2 * np.pi * style.sway_hz * t + phase)
    shift_times = np.cumsum(rng.uniform(4, 10, size=int(n_frames / fps / 4) + 2))
    shift = np.zeros(n_frames)
    side = 1.0
    step = np.zeros((n_frames, 2))  # a short step of the unloaded leg at each weight shift
    for ts in shift_times:
        side = -side
        shift += side * 0.5 * (1 + np.tanh((t - ts) / 0.4))
        if rng.uniform() < 0.6:
            step[:, int(side > 0)] += np.exp(-0.5 * ((t - ts) / 0.12) ** 2)
    shift -= shift.mean()
    aa[:, 0, 1] = sway
    aa[:, 0, 2] = 0.02 * shift
    aa[:, 1, 2] = -0.03 * shift
    aa[:, 2, 2] = -0.03 * shift
    aa[:, 4, 0] = 0.08 + 0.03 * np.clip(shift, 0, None)
    aa[:, 5, 0] = 0.08 + 0.03 * np.clip(-shift, 0, None)
    aa[:, 7, 0] = -0.05
    aa[:, 8, 0] = -0.05
    for leg, (hip, knee) in enumerate(((1, 4), (2, 5))):
        aa[:, hip, 0] -= 0.5 * step[:, leg]
        aa[:, knee, 0] += 0.8 * step[:, leg]
    body = [j for j in range(22) if j != 0]
    aa[:, body, :] += _smooth_noise(rng, (n_frames, len(body), 3), 0.5 * fps, 0.005)
    trans = np.stack([0.03 * shift + 0.01 * sway / style.sway, np.zeros(n_frames), _smooth_noise(rng, n_frames, 2 * fps, 0.02)], -1)
    expressions = _synth_face(rng, syllables, aa[:, 22, 0], n_frames, fps)
    return aa.reshape(n_frames, 165).astype(np.float32), trans.astype(np.float32), expressions.astype(np.float32)


def _phrases(syllables, gap: float = 0.3):
    """Syllables grouped into phrases: a pause over ``gap`` seconds starts a new one."""
    out = []
    for s in syllables:
        if out and s.start - (out[-1][-1].start + out[-1][-1].dur) <= gap:
            out[-1].append(s)
        else:
            out.append([s])
    return out


def _synth_face(rng, syllables, jaw, n_frames: int, fps: int) -> np.ndarray:
    """Expression coefficients [T, 100] that follow the speech as a face does (the first ten move, the rest 0).

    0: mouth opening with the jaw (the syllable envelope); 1: openness by vowel (the first formant: open
    /a/ wide, close /i/ and /u/ narrow); 2: lip rounding against spreading (the second formant: /u/ round,
    /i/ spread); 3: brows raised on each pitch accent; 4: a smile held through a phrase at its own level,
    relaxing in pauses; 5: blinks (0.15 s closures, every 2-6 s and at some phrase ends); 6-9: small
    smooth noise. Syllables past the motion's end are cut.
    """
    t = np.arange(n_frames) / fps
    e = np.zeros((n_frames, 100))
    e[:, 0] = 4.0 * jaw
    for s in syllables:
        i0, i1 = int(s.start * fps), min(int((s.start + s.dur) * fps) + 1, n_frames)
        if i0 >= n_frames:
            break
        env = np.sin(np.linspace(0, np.pi, max(int((s.start + s.dur) * fps) + 1 - i0, 1)))[: i1 - i0]
        f1, f2 = VOWEL_FORMANTS[s.vowel]
        e[i0:i1, 1] += s.loud * (f1 - 450.0) / 200.0 * env
        e[i0:i1, 2] += (1500.0 - f2) / 900.0 * env
        if s.accent:
            e[:, 3] += 0.8 * s.loud * np.exp(-0.5 * ((t - s.start - 0.05) / 0.12) ** 2)
    smile = np.zeros(n_frames)
    blinks = list(np.cumsum(rng.uniform(2.0, 6.0, size=int(n_frames / fps / 2) + 2)))
    for phrase in _phrases(syllables):
        a, b = int(phrase[0].start * fps), min(int((phrase[-1].start + phrase[-1].dur) * fps) + 1, n_frames)
        smile[a:b] = rng.uniform(-0.2, 0.9)
        if rng.uniform() < 0.5:
            blinks.append(phrase[-1].start + phrase[-1].dur + 0.1)
    e[:, 4] = scipy.ndimage.gaussian_filter1d(smile, 0.3 * fps)
    for tb in blinks:
        e[:, 5] += np.clip(np.cos(np.pi * (t - tb) / 0.15), 0, None) * (np.abs(t - tb) < 0.075)
    e[:, 6:10] = _smooth_noise(rng, (n_frames, 4), fps, 0.05)
    return e


README = """This is a SYNTHETIC corpus in the BEAT2 layout, made by `magjax make-data synthetic` (corpus version {version}).
It is not BEAT2 and not human motion capture: the audio is synthesised speech-like sound and the motion
is procedurally generated to follow it. Use it to exercise magjax's pipeline, never to report results
as BEAT2 results.
config: {config}
"""


def read_synthetic_config(root: str | os.PathLike) -> SyntheticConfig:
    """The ``SyntheticConfig`` a synthetic corpus was written with (its README.txt's ``config:`` line).

    Raises ``DataError`` naming the root when it is not a corpus from ``magjax make-data synthetic``."""
    path = os.path.join(os.fspath(root), "README.txt")
    try:
        with open(path) as fh:
            line = next(ln for ln in fh if ln.startswith("config: "))
        return SyntheticConfig(**json.loads(line[len("config: "):]))
    except (OSError, StopIteration, ValueError, TypeError):
        raise DataError(f"{root}: not a synthetic corpus (no config line in {path}); make one with: magjax make-data synthetic") from None


def make_synthetic_corpus(out: str | os.PathLike, cfg: SyntheticConfig = SyntheticConfig()) -> dict:
    """Write a complete BEAT2-format tree under ``out`` and return a summary."""
    out = os.fspath(out)
    for sub in (beat2.MOTION_DIR, beat2.AUDIO_DIR, beat2.TEXT_DIR):
        os.makedirs(os.path.join(out, sub), exist_ok=True)
    speakers = tuple(
        Speaker(SPEAKER_IDS[i], SPEAKER_NAMES[i], emage_speaker_index(SPEAKER_IDS[i])) for i in range(cfg.speakers)
    )
    # whole frames and whole audio samples per clip (T a multiple of 3 at 30 fps / 16 kHz)
    quantum = np.lcm(cfg.fps, cfg.sample_rate) // cfg.sample_rate if cfg.sample_rate % cfg.fps else 1
    frames_of = lambda seconds: int(seconds * cfg.fps) // quantum * quantum
    tail = int(round(cfg.audio_tail_seconds * cfg.sample_rate))
    rows = []
    for si, spk in enumerate(speakers):
        style = _style(np.random.default_rng([cfg.seed, si]))
        n_clips = cfg.clips_per_speaker
        clips = []  # (clip index, split, frames)
        for ci in range(n_clips):
            split = "test" if ci == n_clips - 1 else "val" if ci == n_clips - 2 else "train"
            if si == 0 and cfg.test_clip_seconds and split == "test":
                split = "train"
            clips.append((ci, split, frames_of(cfg.clip_seconds)))
        if si == 0:
            clips += [(n_clips + k, "test", frames_of(sec)) for k, sec in enumerate(cfg.test_clip_seconds)]
        for ci, split, n_frames in clips:
            clip_id = f"{spk.id}_{spk.name}_0_{ci + 1}_{ci + 1}"
            n_samples = n_frames * cfg.sample_rate // cfg.fps + tail
            rng = np.random.default_rng([cfg.seed, si, ci + 1])
            syllables, words = _plan_speech(rng, style, float(n_samples) / cfg.sample_rate)
            audio = _synth_audio(rng, style, syllables, n_samples, cfg.sample_rate)
            poses, trans, expressions = _synth_motion(rng, style, syllables, n_frames, cfg.fps)
            beat2.save_motion(
                os.path.join(out, beat2.MOTION_DIR, clip_id + ".npz"),
                beat2.Motion(poses, trans, style.betas, expressions, cfg.fps),
            )
            write_audio(os.path.join(out, beat2.AUDIO_DIR, clip_id + ".wav"), audio, cfg.sample_rate)
            write_word_intervals(os.path.join(out, beat2.TEXT_DIR, clip_id + ".TextGrid"), words, float(n_samples) / cfg.sample_rate)
            rows.append((clip_id, split, n_frames))
    with open(os.path.join(out, beat2.SPLIT_FILE), "w") as fh:
        fh.write("id,type\n" + "".join(f"{c},{s}\n" for c, s, _ in rows))
    with open(os.path.join(out, "speakers.json"), "w") as fh:
        json.dump(SpeakerSet(speakers, 25).to_json(), fh, indent=1)
    with open(os.path.join(out, "README.txt"), "w") as fh:
        fh.write(README.format(config=json.dumps(dataclasses.asdict(cfg)), version=CORPUS_VERSION))
    return {
        "root": out,
        "version": CORPUS_VERSION,
        "speakers": [s.name for s in speakers],
        "sequences": len(rows),
        "seconds": sum(n for _, _, n in rows) / cfg.fps,
    }
