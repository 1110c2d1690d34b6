"""PyTorch twins of magjax's Flax modules, with upstream key names (EMAGE, MAR), for parity checks and
checkpoint conversion. Needs the ``torch`` extra; randomness is always passed in, never drawn inside."""
