"""Sampling and generation: the window sampler (MAR unmasking rounds, DDPM/DDIM chains) and long-form generation."""
