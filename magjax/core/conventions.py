"""The data conventions every layer shares (BEAT2's and EMAGE's).

* ``SAMPLE_RATE``: audio is 16 kHz mono (BEAT2's ``wave16k``; every feature extractor takes it).
* ``FPS``: motion is 30 frames per second (BEAT2's ``smplxflame_30``); every per-frame feature is on this grid.
* ``PART_NAMES``: EMAGE's three gesture parts, in the order the latent tokens concatenate them
  (their joint sets: ``magjax.body.parts``).
"""

SAMPLE_RATE = 16000
FPS = 30
PART_NAMES = ("upper", "hands", "lower")
