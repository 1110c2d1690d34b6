"""The data conventions every layer shares (BEAT2's and EMAGE's).

* ``SAMPLE_RATE``: audio is 16 kHz mono (BEAT2's ``wave16k``; every feature extractor takes it).
* ``FPS``: motion is 30 frames per second (BEAT2's ``smplxflame_30``); every per-frame feature is on this grid.
* Body parts (EMAGE's three by default, any split a config names): ``magjax.core.parts``.
"""

SAMPLE_RATE = 16000
FPS = 30
