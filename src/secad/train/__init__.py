"""Training: losses, checkpoints, pre-training (optionally distributed) and per-shape fine-tuning."""
