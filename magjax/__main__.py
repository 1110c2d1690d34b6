import sys

from magjax.cli import main

sys.exit(main())
