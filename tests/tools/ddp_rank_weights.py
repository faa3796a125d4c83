"""`lerobot-train` under torchrun, each rank writing what it trained: `rank<R>.pt` in $RT1_RANK_DIR.

Every rank saves, after each of its updates, its own copy of the policy's weights and the actions of
the batch it was given, so a test can check that DDP kept the ranks' weights identical while they
trained on different samples. Everything else is LeRobot's own `lerobot-train`. SIGUSR1 makes a rank
print every thread's stack (where it hangs).
"""

import faulthandler
import os
import signal
from pathlib import Path

import torch
from lerobot.scripts import lerobot_train

_update_policy = lerobot_train.update_policy
_steps: list[dict] = []


def update_policy(train_metrics, policy, batch, optimizer, grad_clip_norm, accelerator, **kwargs):
    result = _update_policy(train_metrics, policy, batch, optimizer, grad_clip_norm, accelerator, **kwargs)
    weights = {k: v.detach().clone() for k, v in accelerator.unwrap_model(policy).state_dict().items()}
    _steps.append({"weights": weights, "actions": batch["action"].detach().clone()})
    torch.save(_steps, Path(os.environ["RT1_RANK_DIR"]) / f"rank{accelerator.process_index}.pt")
    return result


if __name__ == "__main__":
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    lerobot_train.update_policy = update_policy
    lerobot_train.main()
