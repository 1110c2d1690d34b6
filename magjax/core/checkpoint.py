"""orbax checkpoints of a training run: the TrainState plus JSON metadata (config, data-iterator state).

Layout: ``<workdir>/checkpoints/<step>/{state, meta}`` written by ``ocp.CheckpointManager`` (keep N).
orbax writes each step to a temporary directory and renames it when complete, so a checkpoint that a
listing shows is complete; a run killed mid-save resumes from the previous one.
"""

from __future__ import annotations

import logging
import os

import jax
import orbax.checkpoint as ocp

from magjax.core.errors import ModelFileError


class _SynchronousSaves(logging.Filter):
    """magjax waits for every save to finish (``Checkpoints.save``), which orbax counts as time spent "waiting
    for the previous save" and answers with advice to checkpoint less often: advice about a schedule
    magjax chose, so it is not shown."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith("Waiting for previous save to complete")


logging.getLogger("absl").addFilter(_SynchronousSaves())


class Checkpoints:
    """Save and restore ``(state, meta)`` pairs in ``directory``."""

    def __init__(self, directory: str, keep: int = 3):
        self.directory = os.path.abspath(directory)
        self.manager = ocp.CheckpointManager(
            self.directory, item_names=("state", "meta"),
            options=ocp.CheckpointManagerOptions(max_to_keep=keep, create=True),
        )

    def latest_step(self) -> int | None:
        """The newest saved step, or None."""
        return self.manager.latest_step()

    def save(self, step: int, state, meta: dict) -> None:
        """Write ``state`` (a pytree) and ``meta`` (JSON) as step ``step``, and wait until it is on disk."""
        self.manager.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(state), meta=ocp.args.JsonSave(meta)))
        self.manager.wait_until_finished()

    def restore(self, abstract_state, step: int | None = None):
        """(state, meta) of ``step`` (default latest) restored into the shapes/shardings of ``abstract_state``."""
        step = self.latest_step() if step is None else step
        if step is None:
            raise ModelFileError(f"no checkpoint in {self.directory}")
        try:
            out = self.manager.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract_state),
                                                                     meta=ocp.args.JsonRestore()))
        except (ValueError, KeyError, FileNotFoundError, OSError) as exc:
            raise ModelFileError(f"{self.directory}/{step}: cannot restore this checkpoint into the model ({type(exc).__name__}: "
                                 f"{str(exc).splitlines()[0][:200]}); is it a checkpoint of this model and config?") from None
        return out.state, out.meta

    def restore_params(self, abstract_params, which: str = "ema_params", step: int | None = None):
        """Only the ``which`` params of the saved state (default the EMA params), restored into the shapes
        of ``abstract_params`` (``jax.eval_shape`` of the model's init): no optimiser state is built or read."""
        step = self.latest_step() if step is None else step
        if step is None:
            raise ModelFileError(f"no checkpoint in {self.directory}")
        item = {which: abstract_params}
        try:
            out = self.manager.restore(step, args=ocp.args.Composite(state=ocp.args.PyTreeRestore(
                item=item, restore_args=ocp.checkpoint_utils.construct_restore_args(item), partial_restore=True)))
        except (ValueError, KeyError, FileNotFoundError, OSError) as exc:
            raise ModelFileError(f"{self.directory}/{step}: cannot restore this checkpoint into the model ({type(exc).__name__}: "
                                 f"{str(exc).splitlines()[0][:200]}); is it a checkpoint of this model and config?") from None
        return out.state[which]

    def read_meta(self, step: int | None = None) -> dict:
        """The JSON metadata of ``step`` (default the latest); ModelFileError when there is none or it is damaged."""
        step = self.latest_step() if step is None else step
        if step is None:
            raise ModelFileError(f"no checkpoint in {self.directory}")
        try:
            return self.manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore())).meta
        except (ValueError, KeyError, FileNotFoundError, OSError) as exc:
            raise ModelFileError(f"{self.directory}/{step}: the checkpoint is damaged or incomplete ({type(exc).__name__}); "
                                 "delete this step directory to fall back to the previous checkpoint, or retrain") from None

    def close(self) -> None:
        """Finish pending writes and release the manager."""
        self.manager.close()


def find_checkpoints(path: str) -> Checkpoints:
    """A run directory (``<path>/checkpoints``) or a checkpoints directory itself."""
    if not os.path.isdir(path):
        raise ModelFileError(f"checkpoint directory not found: {path}")
    sub = os.path.join(path, "checkpoints")
    ck = Checkpoints(sub if os.path.isdir(sub) else path)
    if ck.latest_step() is None:
        raise ModelFileError(f"{path}: no complete checkpoint in it; pass a training workdir (with checkpoints/) of magjax train")
    return ck


def abstract(tree):
    """ShapeDtypeStructs (with shardings) of a pytree of arrays, for restoring into."""
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=getattr(x, "sharding", None)), tree)
