"""Shared fixtures. 8 fake CPU devices for sharding tests (set before jax is imported)."""

import os

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=8")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import pathlib  # noqa: E402

import pytest  # noqa: E402

from magjax.data.synthetic import SyntheticConfig, make_synthetic_corpus  # noqa: E402

TINY = SyntheticConfig(speakers=2, minutes=0.6, clip_seconds=12.0)


@pytest.fixture(scope="session")
def tiny_corpus(tmp_path_factory) -> pathlib.Path:
    """The tiny synthetic corpus (2 speakers x 3 clips of 12 s), made once per session. Read-only."""
    root = tmp_path_factory.mktemp("tiny_corpus")
    make_synthetic_corpus(root, TINY)
    return root


@pytest.fixture(scope="session")
def smplx_model_file(tmp_path_factory) -> pathlib.Path:
    from smplx_file import write_synthetic_smplx

    return write_synthetic_smplx(tmp_path_factory.mktemp("smplx_models"))
