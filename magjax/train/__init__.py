"""Training machinery shared by every stage: sharding, optimiser, state, checkpoints, metrics, loop."""
