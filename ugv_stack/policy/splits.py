"""Seed pools: generated fields for training and for evaluation never overlap."""

TRAIN_FIELD_SEEDS = range(0, 1_000_000)  # fields the trainer may draw
EVAL_FIELD_SEEDS = range(1_000_000_000, 1_001_000_000)  # fields only evaluation draws
EVAL_EPISODE_SEED_OFFSET = 10_000_000  # eval episode seeds start here (training uses < 1e6)
