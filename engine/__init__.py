"""Training engine: preprocessing, checkpoints, schedules, the trainer loop and sweep tables."""
