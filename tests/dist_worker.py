"""One process of the two-process (jax.distributed, gloo) training test. Not collected by pytest."""

import os
import sys

_flags = [f for f in os.environ.get("XLA_FLAGS", "").split() if not f.startswith("--xla_force_host_platform_device_count")]
os.environ["XLA_FLAGS"] = " ".join(_flags + ["--xla_force_host_platform_device_count=1"])  # the suite's codegen, one device
os.environ["JAX_PLATFORMS"] = "cpu"

from magjax.train.sharding import initialize_distributed  # noqa: E402


def main():
    port, pid, cache, workdir, out = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4], sys.argv[5]
    initialize_distributed(f"127.0.0.1:{port}", 2, pid)
    import jax
    import numpy as np
    from train_setup import small_task

    from magjax.train.loop import train

    task, optim, tcfg = small_task()
    out_state = train(task, optim, tcfg, cache, workdir, progress=False)["state"]
    assert jax.device_count() == 2 and jax.process_count() == 2
    if pid == 0:
        flat = {"/".join(str(getattr(k, "key", k)) for k in path): np.asarray(v)
                for path, v in jax.tree_util.tree_flatten_with_path(out_state.params)[0]}
        np.savez(out, **flat)


if __name__ == "__main__":
    main()
