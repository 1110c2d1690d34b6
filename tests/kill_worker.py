"""A small training run that the SIGKILL test kills at chosen moments. Not collected by pytest."""

import os
import sys

_flags = [f for f in os.environ.get("XLA_FLAGS", "").split() if not f.startswith("--xla_force_host_platform_device_count")]
os.environ["XLA_FLAGS"] = " ".join(_flags + ["--xla_force_host_platform_device_count=1"])  # the suite's codegen, one device
os.environ["JAX_PLATFORMS"] = "cpu"


def main():
    cache, workdir, steps, ckpt_every = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    from train_setup import small_task

    from magjax.train.loop import train

    task, optim, tcfg = small_task(steps=steps, parts=("upper",))
    tcfg = tcfg.__class__(**{**tcfg.__dict__, "ckpt_every": ckpt_every, "keep": 3})
    out = train(task, optim, tcfg, cache, workdir, progress=False, num_devices=1)
    print(f"ended at step {out['step']} stopped_by {out['stopped_by']}", flush=True)


if __name__ == "__main__":
    main()
