"""Training T3: `trainer` (the one trainer: phase I, phase II, fine-tuning), `loop` (distributed set-up, lr
schedule, parameter groups, run-directory helpers), `evaluate` (val metrics, MAE grids), `cpu` (CPU precision and
allocator), `plots` (loss curves), `attention` (attention-rollout panels).

`from tacsim.t3.train import train, Trainer` works; the trainer is imported on first use, so that importing a
light submodule (e.g. `tacsim.t3.train.cpu`) does not load the whole trainer (timm, torchvision, tensorboard).
"""
__all__ = ["Trainer", "train"]


def __getattr__(name):
    if name in __all__:
        from tacsim.t3.train import trainer

        return getattr(trainer, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
