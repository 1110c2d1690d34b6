"""Builders for tests and benchmarks: random-weight models and parameters, test avatars (nothing downloaded)."""
