"""The data conventions every layer shares (BEAT2's and EMAGE's).

* ``SAMPLE_RATE``: audio is 16 kHz mono (BEAT2's ``wave16k``; every feature extractor takes it).
* ``FPS``: motion is 30 frames per second (BEAT2's ``smplxflame_30``); every per-frame feature is on this grid;
  ``SAMPLES_PER_FRAME`` audio samples a frame.
* ``NUM_JOINTS``: SMPL-X's 55 joints, 3 axis-angle values each in a 165-d pose.
* ``HINT_JOINS``: how a gesture hint's kept frames meet the generated ones (``magjax.generation.hints``).
* Body parts (EMAGE's three by default, any split a config names): ``magjax.core.parts``.
"""

SAMPLE_RATE = 16000
FPS = 30
#: audio samples per motion frame (a chunk starting on a multiple of 3 frames falls on a whole sample)
SAMPLES_PER_FRAME = SAMPLE_RATE / FPS
#: channels of EMAGE's onset + amplitude feature (``magjax.features.audio.onset_amplitude``); the low-level audio
#: features a model reads are the MFCCs and these two
ONSET_AMP_DIM = 2
#: SMPL-X's joints, in the order of BEAT2's 165-d ``poses`` (``magjax.body.skeleton``)
NUM_JOINTS = 55
#: how a gesture hint's kept frames and the generated ones meet (``magjax.generation.hints``; the first is the default)
HINT_JOINS = ("offset", "blend", "cut", "decode")
