"""magjax's scripts beside the library: the benchmarks (``python -m scripts.bench``, run from the repository root)
and the tools that build assets, audit the JAX API, check the demo and make the offline wheelhouse."""
