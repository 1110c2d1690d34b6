"""Builders for tests and benchmarks: random-weight models and parameters, test avatars (nothing downloaded),
and the headless Chromium and ``magjax serve`` harness the page's tests and its latency benchmark drive."""
