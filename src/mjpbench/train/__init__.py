"""Training: the paper's four stages, its optimizer and schedule, checkpoints, scale-out."""
