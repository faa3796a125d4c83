"""RT-1's optimizer preset: Adam (``--optimizer.type=rt1_adam``, what ``RT1Config.get_optimizer_preset`` gives)."""

from dataclasses import dataclass

import torch
from lerobot.optim import AdamConfig, OptimizerConfig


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
