"""Training entry point: `python -m train` (see hrp4_mjx.rl.training)."""
