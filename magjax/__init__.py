"""magjax: MAG (multi-modal aligned masked autoregressive co-speech gesture generation) in JAX/Flax."""

__version__ = "0.1.0"
