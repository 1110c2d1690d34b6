"""Flax Linen models: the per-part motion VAE (MTA-VAE), and later the fusion block, MAR and diffusion head."""
