"""The shipped config files (installed as the package ``magjax.configs``; see magjax/core/config.py)."""
