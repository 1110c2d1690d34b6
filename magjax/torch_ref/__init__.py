"""PyTorch twins of magjax's Flax modules, with upstream key names (EMAGE, MAR), for parity checks and
checkpoint conversion, and ``parity`` (``magjax parity``), which checks each module against its twin.
Needs the ``torch`` extra; randomness is always passed in, never drawn inside."""

try:
    import torch  # noqa: F401
except ImportError:
    from magjax.core.errors import MagjaxError

    raise MagjaxError("magjax's torch reference needs the torch extra: pip install 'magjax[torch]'") from None
