"""CPU kernels XLA does not have, as XLA FFI custom calls built from their C++ source on first use."""
