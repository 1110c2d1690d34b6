"""``python -m magjax``: the ``magjax`` command."""

import sys

from magjax.cli import main

sys.exit(main())
