"""Training T3: `trainer` (the one trainer: phase I, phase II, fine-tuning), `loop` (distributed set-up, lr
schedule, parameter groups, run-directory helpers), `evaluate` (val metrics, MAE grids), `cpu` (CPU precision and
allocator), `plots` (loss curves), `attention` (attention-rollout panels)."""
from tacsim.t3.train.trainer import Trainer, train

__all__ = ["Trainer", "train"]
