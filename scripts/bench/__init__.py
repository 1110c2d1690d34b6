"""The benchmarks: one package, one command line (``python -m scripts.bench TOPIC ...``, ``__main__``).

Each topic is a module with a ``main(argv)``; the throughput sections (``sections``) run several in one
process. What they share: ``timing`` (``median_time``, the run's ``meta``, ``write_json``, ``topic_parser``),
``fixtures`` (speech, random-weight generators, the trained run a quality topic scores), ``models`` (both stages
at tiny and paper size with random weights) and ``hardware`` (the machine's GEMM and memory ceilings). Results go
to BENCHMARKS.md with command, commit and machine; they are never asserted in tests."""
