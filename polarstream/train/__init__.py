"""Training: sector-wise losses with context, optimiser and schedule, checkpoints, DDP, the CLI."""
