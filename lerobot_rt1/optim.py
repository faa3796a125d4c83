"""RT-1's optimizer and learning-rate presets: Adam (``--optimizer.type=rt1_adam``, what
``RT1Config.get_optimizer_preset`` gives) and, where ``RT1Config.optimizer_schedule`` asks for one, a warm-up
then cosine decay (``--scheduler.type=rt1_cosine_decay``). RT-1's own training keeps the rate constant."""

import math
from dataclasses import dataclass

import torch
from lerobot.optim import AdamConfig, OptimizerConfig
from lerobot.optim.schedulers import LRSchedulerConfig
from torch.optim.lr_scheduler import LambdaLR


@OptimizerConfig.register_subclass("rt1_adam")
@dataclass
class RT1AdamConfig(AdamConfig):
    """LeRobot's ``adam`` plus torch's ``fused`` switch. None (the preset): fused, one kernel over all
    parameters, wherever torch has that kernel for them (CPU and CUDA floats); the same update as the
    per-parameter loop up to rounding. True / False force it on / off."""

    fused: bool | None = None

    def build(self, params) -> torch.optim.Optimizer:
        params = list(params)
        fused = self.fused
        if fused is None:
            tensors = [p for group in params for p in (group["params"] if isinstance(group, dict) else [group])]
            fused = bool(tensors) and all(p.is_floating_point() and p.device.type in ("cpu", "cuda") for p in tensors)
        return torch.optim.Adam(params, lr=self.lr, betas=self.betas, eps=self.eps, weight_decay=self.weight_decay,
                                fused=fused or None)


@LRSchedulerConfig.register_subclass("rt1_cosine_decay")
@dataclass
class RT1CosineDecayConfig(LRSchedulerConfig):
    """The rate rises linearly to the optimizer's ``lr`` over ``num_warmup_steps``, then falls along a half
    cosine to ``final_lr_ratio * lr`` over ``num_decay_steps`` and stays there.

    ``num_decay_steps`` None: the rest of the run (``--steps`` minus the warm-up). A fixed number keeps the
    schedule when a run is continued to more steps (``--resume=true`` with a larger ``--steps``), where LeRobot's
    own cosine schedules stretch or rescale to the new total.
    """

    num_warmup_steps: int = 0
    num_decay_steps: int | None = None
    final_lr_ratio: float = 0.0

    def __post_init__(self) -> None:
        if self.num_warmup_steps < 0:
            raise ValueError(f"num_warmup_steps must be >= 0, not {self.num_warmup_steps}")
        if self.num_decay_steps is not None and self.num_decay_steps < 1:
            raise ValueError(f"num_decay_steps must be >= 1 or None (the rest of the run), not {self.num_decay_steps}")
        if not 0.0 <= self.final_lr_ratio <= 1.0:
            raise ValueError(f"final_lr_ratio must lie in [0, 1], not {self.final_lr_ratio}")

    def lr_factor(self, step: int, num_training_steps: int) -> float:
        """The multiple of ``lr`` used at optimizer step ``step`` (0-based) of a ``num_training_steps`` run."""
        warmup = self.num_warmup_steps
        if step < warmup:
            return (step + 1) / warmup
        decay = self.num_decay_steps if self.num_decay_steps is not None else max(1, num_training_steps - warmup)
        progress = min(1.0, (step - warmup) / decay)
        return self.final_lr_ratio + (1.0 - self.final_lr_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))

    def build(self, optimizer: torch.optim.Optimizer, num_training_steps: int) -> LambdaLR:
        return LambdaLR(optimizer, lambda step: self.lr_factor(step, num_training_steps))
