"""The CPU-sized training step of this checkout against another commit's, in alternating child processes.

    git worktree add /tmp/rt1_da8dee5 da8dee5
    python benchmarks/compare_commits.py /tmp/rt1_da8dee5 --output benchmarks/results/compare_da8dee5_amd.json

Each child imports ``lerobot_rt1`` from one checkout (``PYTHONPATH``) and times fp32 training steps of
``configs/metaworld_cpu.json``'s model at batch 16 on a fixed random batch: forward, backward, grad
clipping and the policy's own optimizer preset, only through the API both commits share. Variants:
``other`` (the other checkout, glibc's defaults: what it shipped), ``this`` (this checkout in the
environment the project's launcher gives ``lerobot-train``: ``CPU_TRAINING_ENV``) and ``this_plain`` (this
checkout without it, as a bare ``lerobot-train`` in a shell runs), and ``this`` with each automatic training
setting off in turn (``this_no_tap_grad``: ``cpu_depthwise_tap_grad=False``; ``this_unfused_adam``: the
preset's Adam unfused), so that each setting's own gain is measured in the same run. The variants run one after another,
``--rounds`` times, so that all see the same machine; medians over all steps of a variant, speed-ups
against ``other``. Prints JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))
sys.path.insert(0, str(ROOT / "benchmarks"))
from benchmark import ISA_CAPS, _cpu_flags, _cpu_name  # noqa: E402
from scheduling import CPU_TRAINING_ENV  # noqa: E402

CHILD = r"""
import json, sys, time
import torch
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.utils.constants import ACTION_TOKENS
import lerobot_rt1
from lerobot_rt1.configuration_rt1 import RT1Config
from lerobot_rt1.modeling_rt1 import OBS_INSTRUCTION, RT1Policy

steps, batch_size, options = int(sys.argv[1]), int(sys.argv[2]), json.loads(sys.argv[3])
torch.manual_seed(0)
config = RT1Config(pretrained_backbone_weights=None, device="cpu", vision_backbone="efficientnet_b0",
                   image_size=(96, 96), n_obs_steps=3, num_image_tokens=8, dim_model=128, num_layers=4,
                   num_heads=4, head_dim=32, dropout=0.1, optimizer_lr=3e-4, **options.get("config", {}))
config.input_features = {"observation.images.cam": PolicyFeature(FeatureType.VISUAL, (3, 96, 96))}
config.output_features = {"action": PolicyFeature(FeatureType.ACTION, (4,))}
policy = RT1Policy(config).train()
preset = config.get_optimizer_preset()
if "fused" in options:
    preset.fused = options["fused"]
optimizer = preset.build(policy.parameters())
t = config.n_obs_steps
batch = {"observation.images.cam": torch.rand(batch_size, t, 3, 96, 96),
         OBS_INSTRUCTION: torch.randn(batch_size, 512),
         ACTION_TOKENS: torch.randint(0, config.num_bins, (batch_size, t, 4)),
         "action_is_pad": torch.zeros(batch_size, t, dtype=torch.bool)}
times = []
for i in range(steps + 2):
    start = time.perf_counter()
    loss, _ = policy.forward(batch)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(policy.parameters(), config.optimizer_grad_clip_norm)
    optimizer.step()
    optimizer.zero_grad(set_to_none=True)
    if i >= 2:
        times.append((time.perf_counter() - start) * 1e3)
print(json.dumps({"step_ms": times, "package": lerobot_rt1.__file__, "loss": loss.item(),
                  "optimizer": type(optimizer).__name__ + (" fused" if optimizer.defaults.get("fused") else "")}))
"""


def child(checkout: Path, allocator: bool, steps: int, batch_size: int, options: dict | None = None) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in CPU_TRAINING_ENV}
    env = {**env, **(CPU_TRAINING_ENV if allocator else {}), "PYTHONPATH": str(checkout)}
    proc = subprocess.run([sys.executable, "-c", CHILD, str(steps), str(batch_size), json.dumps(options or {})],
                          capture_output=True, text=True, env=env, cwd=checkout)
    if proc.returncode != 0:
        raise SystemExit(f"compare_commits.py: error: the child for {checkout} failed:\n{proc.stderr[-3000:]}")
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    if not Path(result["package"]).resolve().is_relative_to(checkout.resolve()):
        raise SystemExit(f"compare_commits.py: error: the child for {checkout} imported {result['package']}")
    return result


def commit_of(checkout: Path) -> str:
    """The checkout's short commit, ``+changes`` where its files differ from it."""
    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(checkout), *args], capture_output=True, text=True).stdout.strip()

    return (git("rev-parse", "--short", "HEAD") or "?") + ("+changes" if git("status", "--porcelain", "-uno") else "")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("other", type=Path, help="a checkout of the other commit (git worktree add ...)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=12, help="timed steps per child (after 2 warm-up steps)")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--output", help="also write the JSON here")
    args = parser.parse_args()
    if not (args.other / "lerobot_rt1/__init__.py").is_file():
        parser.exit(2, f"{parser.prog}: error: {args.other}: not a checkout of this project (no lerobot_rt1/)\n")
    variants = {"other": (args.other, False, {}), "this": (ROOT, True, {}), "this_plain": (ROOT, False, {}),
                "this_no_tap_grad": (ROOT, True, {"config": {"cpu_depthwise_tap_grad": False}}),
                "this_unfused_adam": (ROOT, True, {"fused": False})}
    runs: dict[str, list[dict]] = {name: [] for name in variants}
    for _ in range(args.rounds):
        for name, (checkout, allocator, options) in variants.items():
            runs[name].append(child(checkout, allocator, args.steps, args.batch_size, options))
    rows = {}
    for name, results in runs.items():
        times = [t for r in results for t in r["step_ms"]]
        rows[name] = {"commit": commit_of(variants[name][0]), "launcher_env": variants[name][1],
                      "options": variants[name][2],
                      "optimizer": results[0]["optimizer"], "step_ms": round(statistics.median(times), 1),
                      "per_round_ms": [round(statistics.median(r["step_ms"]), 1) for r in results],
                      "steps": len(times)}
    for name in rows:
        rows[name]["speedup_over_other"] = round(rows["other"]["step_ms"] / rows[name]["step_ms"], 3)
    # each automatic setting's own gain: the step without it over the step with everything on
    gains = {"launcher_env (glibc allocator settings)": "this_plain", "cpu_depthwise_tap_grad": "this_no_tap_grad",
             "fused_adam": "this_unfused_adam"}
    rows["setting_gains"] = {setting: round(rows[off]["step_ms"] / rows["this"]["step_ms"], 3)
                             for setting, off in gains.items()}
    result = {"machine": {"name": _cpu_name(), "cpu_flags": _cpu_flags(),
                          "isa_caps": {k: os.environ[k] for k in ISA_CAPS if k in os.environ}},
              "model": "configs/metaworld_cpu.json (B0, 96x96, 3 frames), fp32",
              "batch_size": args.batch_size, "rounds": args.rounds, **rows}
    text = json.dumps(result, indent=2)
    print(text)
    if args.output:
        Path(args.output).write_text(text + "\n")


if __name__ == "__main__":
    main()
