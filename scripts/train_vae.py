"""Thin entry point for stage 1: the same as ``magjax train vae ...``.

    python scripts/train_vae.py --config configs/mtavae_beat2.py:vae,tiny --data CACHE --workdir W
"""

import sys

from magjax.cli import main

if __name__ == "__main__":
    sys.exit(main(["train", "vae", *sys.argv[1:]]))
