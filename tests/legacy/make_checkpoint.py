"""Write ``tests/legacy/checkpoint_6f84f8e/``: a 2-step ``lerobot-train`` run of a small RT-1 with
state, language and ``use_compile: true``, slimmed (``slim.py``), its batch-norm statistics recomputed
for the rebuilt weights (so that frames, instruction and state all move the logits), and the logits,
tokens and actions that commit's code chose from it.

Run with commit 6f84f8e's package first on the path, from the repo root::

    git worktree add /tmp/rt1_6f84f8e 6f84f8e
    PYTHONPATH=/tmp/rt1_6f84f8e:examples MUJOCO_GL=egl python tests/legacy/make_checkpoint.py

``tests/test_legacy_checkpoint.py`` loads it with today's code: it must act as that code did and resume.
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


def act(checkpoint: Path, steps: int = 8) -> dict:
    """The closed-loop logits (B, A, V), their tokens and the un-binned actions for ``observations()``."""
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_rt1 import RT1Policy

    policy = RT1Policy.from_pretrained(checkpoint).eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    logits, tokens, actions = [], [], []
    for observation in observations(steps):
        step_logits = policy.step_logits(pre(observation))
        step = step_logits.argmax(-1)
        logits.append(step_logits.tolist())
        tokens.append(step.tolist())
        actions.append(post(step).tolist())
    return {"logits": logits, "tokens": tokens, "actions": actions}


def calibrate_batch_norms(checkpoint: Path, out_weights: Path) -> None:
    """Recompute every batch norm's running statistics for ``checkpoint``'s (rebuilt) weights over frames
    like ``observations()``' and write them, whole, into the slim weights file ``out_weights``: random
    convolution weights under the trained statistics scale the image signal away, so that frames would
    not move the logits."""
    from lerobot.policies.factory import make_pre_post_processors
    from safetensors.torch import load_file, save_file
    from slim import SIDECAR

    from lerobot_rt1 import RT1Policy
    from lerobot_rt1.modeling_rt1 import OBS_INSTRUCTION

    policy = RT1Policy.from_pretrained(checkpoint)
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    norms = [m for m in policy.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    for norm in norms:
        norm.reset_running_stats()
        norm.momentum = None  # a plain average over the batches below
    policy.model.vision.train()
    with torch.no_grad():
        for observation in observations(16):
            batch = pre(observation)
            policy.model.vision(batch[CAM], batch[OBS_INSTRUCTION])
    names = {k for k in policy.state_dict() if k.rsplit(".", 1)[-1] in ("running_mean", "running_var",
                                                                            "num_batches_tracked")}
    tensors = load_file(out_weights)
    tensors.update({k: v.contiguous() for k, v in policy.state_dict().items() if k in names})
    save_file(tensors, out_weights)
    sidecar = out_weights.with_name(out_weights.name + SIDECAR)
    specs = json.loads(sidecar.read_text())
    sidecar.write_text(json.dumps({k: v for k, v in specs.items() if k not in names}, indent=1, sort_keys=True)
                       + "\n")


def main() -> None:
    import lerobot_rt1

    package = Path(lerobot_rt1.__file__).parent  # the code that chose the recorded actions
    commit = subprocess.run(["git", "-C", str(package), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        make_dataset(tmp / "ds", n_episodes=3, episode_length=8)
        lerobot_cli("lerobot-train", *train_args(tmp / "ds", tmp / "run", steps=2), "--policy.use_state=true",
                    "--policy.use_compile=true", "--policy.compile_backend=aot_eager", "--seed=1000")
        if OUT.exists():
            shutil.rmtree(OUT)
        slim(tmp / "run/checkpoints/000002", OUT)
        calibrate_batch_norms(materialize(OUT, tmp / "rebuilt") / "pretrained_model",
                              OUT / "pretrained_model/model.safetensors")
        expected = act(materialize(OUT, tmp / "calibrated") / "pretrained_model")
    (OUT / "expected_actions.json").write_text(json.dumps({"commit": commit, **expected}) + "\n")
    print(f"wrote {OUT} ({sum(f.stat().st_size for f in OUT.rglob('*') if f.is_file()) / 1e3:.0f} kB)")


if __name__ == "__main__":
    main()
