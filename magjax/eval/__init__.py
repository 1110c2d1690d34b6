"""Evaluation: the field's metrics (FGD, beat consistency, L1 diversity) computed EMAGE's way."""
