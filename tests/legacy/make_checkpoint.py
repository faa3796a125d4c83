"""Write ``tests/legacy/checkpoint_6f84f8e/``: a 2-step ``lerobot-train`` run of a small RT-1 with
state and language, slimmed (``slim.py``), and the actions that commit's code chose from it.

Run at commit 6f84f8e (``git checkout 6f84f8e -- lerobot_rt1``, then this script from the repo root).
``tests/test_legacy_checkpoint.py`` loads it with today's code: it must act identically and resume.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import torch  # noqa: E402
from helpers import lerobot_cli, make_dataset, train_args  # noqa: E402
from slim import materialize, slim  # noqa: E402

OUT = HERE / "checkpoint_6f84f8e"
CAM = "observation.images.cam"


def observations(steps: int = 8) -> list[dict]:
    """The fixed closed-loop inputs the recorded actions answer (what an env gives the preprocessor)."""
    generator = torch.Generator().manual_seed(7)
    tasks = ["push the block to the left", "push the block to the right"]
    return [{CAM: torch.rand(2, 3, 48, 64, generator=generator),
             "observation.state": torch.randn(2, 2, generator=generator), "task": tasks} for _ in range(steps)]


def act(checkpoint: Path) -> dict:
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_rt1 import RT1Policy

    policy = RT1Policy.from_pretrained(checkpoint).eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    tokens, actions = [], []
    for observation in observations():
        batch = pre(observation)
        step = policy.select_action(batch)
        tokens.append(step.tolist())
        actions.append(post(step).tolist())
    return {"tokens": tokens, "actions": actions}


def main() -> None:
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        make_dataset(tmp / "ds", n_episodes=3, episode_length=8)
        lerobot_cli("lerobot-train", *train_args(tmp / "ds", tmp / "run", steps=2), "--policy.use_state=true",
                    "--seed=1000")
        if OUT.exists():
            shutil.rmtree(OUT)
        slim(tmp / "run/checkpoints/000002", OUT)
        expected = act(materialize(OUT, tmp / "rebuilt") / "pretrained_model")
    (OUT / "expected_actions.json").write_text(json.dumps({"commit": commit, **expected}) + "\n")
    print(f"wrote {OUT} ({sum(f.stat().st_size for f in OUT.rglob('*') if f.is_file()) / 1e3:.0f} kB)")


if __name__ == "__main__":
    main()
