"""What every layer shares: errors, checkpoints, weight files, the body's parts and the conventions (frame rate, joints,
audio rate)."""
