"""Peak dense matmul throughput per chip, for model-FLOP utilisation (MFU) in the training logs.

Vendors' dense (no sparsity) figures in FLOP/s per chip (a GPU, or a TPU chip). The fp32 column is what
a float32 matmul runs at under JAX's default precision: TF32 tensor cores on NVIDIA Ampere and later, one
bf16 pass on TPU; under ``jax_default_matmul_precision=highest`` NVIDIA's fp32 column is the plain
fp32 rate. Unknown devices (CPUs among them) have no peak, and no MFU is logged.
"""

from __future__ import annotations

import jax

T = 1e12
# device_kind prefix (lower case) -> (bf16, fp32 at default precision, fp32 at highest precision)
PEAKS: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("nvidia h100 pcie", (756 * T, 378 * T, 51 * T)),
    ("nvidia h100", (989 * T, 494 * T, 67 * T)),  # SXM (device_kind "NVIDIA H100 80GB HBM3")
    ("nvidia h200", (989 * T, 494 * T, 67 * T)),
    ("nvidia a100", (312 * T, 156 * T, 19.5 * T)),
    ("nvidia l4", (121 * T, 60 * T, 30 * T)),
    ("tpu v4", (275 * T, 275 * T, 275 * T / 6)),
    ("tpu v5 lite", (197 * T, 197 * T, 197 * T / 6)),  # v5e
    ("tpu v5e", (197 * T, 197 * T, 197 * T / 6)),
    ("tpu v5p", (459 * T, 459 * T, 459 * T / 6)),
    ("tpu v5", (459 * T, 459 * T, 459 * T / 6)),
    ("tpu v6 lite", (918 * T, 918 * T, 918 * T / 6)),  # v6e (Trillium)
)


def peak_flops(device_kind: str, compute_dtype: str = "float32", precision: str | None = None) -> float | None:
    """Peak FLOP/s of one chip of ``device_kind`` for matmuls in ``compute_dtype`` ("bfloat16" or
    "float32"), or None when the device is not in the table."""
    kind = device_kind.lower()
    for prefix, (bf16, fp32, fp32_highest) in PEAKS:
        if kind.startswith(prefix):
            if compute_dtype == "bfloat16":
                return bf16
            return fp32_highest if (precision or "").lower() in ("highest", "float32") else fp32
    return None


def device_peak(compute_dtype: str = "float32") -> tuple[str, float | None]:
    """(device kind, peak FLOP/s per chip or None) of this process's first device."""
    kind = jax.devices()[0].device_kind
    return kind, peak_flops(kind, compute_dtype, jax.config.jax_default_matmul_precision)
