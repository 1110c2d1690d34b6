"""The shipped config files (installed as the package ``magjax.configs``; see magjax/config.py)."""
