"""The model card (``README.md``) every saved RT-1 checkpoint carries.

``RT1Policy.save_pretrained`` writes it (``write_for_policy``: every ``lerobot-train`` checkpoint) and
``push_to_hub`` uploads it (``hub_card``); ``python -m lerobot_rt1.model_card --checkpoint DIR --eval-info
eval_info.json`` rewrites it with evaluation results. Offline: nothing here touches the network.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

from lerobot_rt1.configuration_rt1 import RT1Config

# Fields that describe the run or the machine, not the model.
_NOT_ARCHITECTURE = {"input_features", "output_features", "device", "push_to_hub", "repo_id", "private", "tags",
                     "license", "pretrained_path", "pretrained_revision", "use_peft", "dataset_fps", "dataset_tasks"}

CITATION = """@article{brohan2022rt1,
  title   = {RT-1: Robotics Transformer for Real-World Control at Scale},
  author  = {Brohan, Anthony and others},
  journal = {arXiv preprint arXiv:2212.06817},
  year    = {2022}
}"""


def differences_from_rt1(config: RT1Config) -> list[tuple[str, object, object]]:
    """(field, this config's value, RT-1's default) for every model field that differs."""
    default = RT1Config(device="cpu")
    rows = []
    for f in dataclasses.fields(RT1Config):
        if f.name in _NOT_ARCHITECTURE:
            continue
        mine, theirs = getattr(config, f.name), getattr(default, f.name)
        if isinstance(mine, tuple | list) and isinstance(theirs, tuple | list):
            mine, theirs = list(mine), list(theirs)
        if mine != theirs:
            rows.append((f.name, mine, theirs))
    return rows


def _value(v: object) -> str:
    if hasattr(v, "value"):  # enums (normalization modes)
        return str(v.value)
    if isinstance(v, dict):
        return ", ".join(f"{k}: {_value(x)}" for k, x in v.items())
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def model_card(
    config: RT1Config,
    *,
    num_parameters: int | None = None,
    dataset: dict | None = None,
    training: dict | None = None,
    evaluation: dict | None = None,
    repo_id: str | None = None,
) -> str:
    """Markdown (with Hub metadata) describing an RT-1 checkpoint.

    dataset: ``repo_id`` and, when known, ``episodes``, ``frames``, ``fps``. training: ``steps``,
    ``batch_size``, ``seed`` (each optional). evaluation: an ``eval_info.json`` dict of ``lerobot-eval``,
    with an optional ``env`` label.
    """
    datasets = [dataset["repo_id"]] if dataset and dataset.get("repo_id") else []
    meta = ["---", f"license: {config.license or 'apache-2.0'}", "library_name: lerobot", "pipeline_tag: robotics",
            "tags:", *[f"- {t}" for t in dict.fromkeys(["robotics", "lerobot", "rt1", *(config.tags or [])])]]
    if datasets:
        meta += ["datasets:", *[f"- {d}" for d in datasets]]
    meta.append("---")

    state = f"`observation.state` {tuple(config.robot_state_feature.shape)}" if config.use_state else "not used"
    cameras = ", ".join(f"`{k}` {tuple(v.shape)}" for k, v in config.image_features.items()) or "none"
    size = f" ({num_parameters / 1e6:.1f} M parameters)" if num_parameters else ""
    lines = [
        *meta, "",
        "# RT-1 policy for LeRobot", "",
        f"An RT-1 policy{size}: Robotics Transformer 1 (Brohan et al. 2022, "
        "[arXiv:2212.06817](https://arxiv.org/abs/2212.06817)), trained with LeRobot's `lerobot-train` through the "
        "`lerobot_policy_rt1` plugin. Each camera frame goes through a FiLM-EfficientNet conditioned on the "
        "instruction (Universal Sentence Encoder, 512-d), TokenLearner compresses it to a few tokens, and a "
        f"decoder-only transformer over {config.n_obs_steps} frames predicts one of {config.num_bins} tokens per "
        "action dimension.", "",
        "## Inputs and outputs", "",
        f"- cameras: {cameras}, resized to {tuple(config.image_size)}",
        f"- instruction: {'the `task` string' if config.instruction_key is None else f'`{config.instruction_key}`'}",
        f"- state: {state}",
        f"- action: {config.action_dim}-d, {config.num_bins} bins per dimension ({config.action_binning} binning)", "",
        "## Configuration", "",
    ]
    diffs = differences_from_rt1(config)
    if diffs:
        lines += ["Fields that differ from RT-1's published configuration (all others are RT-1's):", "",
                  "| field | this checkpoint | RT-1 |", "|---|---|---|",
                  *[f"| `{name}` | {_value(mine)} | {_value(theirs)} |" for name, mine, theirs in diffs]]
    else:
        lines.append("RT-1's published configuration, unchanged.")
    lines += ["", "## Training", ""]
    if dataset or training:
        if dataset:
            extra = ", ".join(f"{dataset[k]} {k}" for k in ("episodes", "frames") if dataset.get(k) is not None)
            fps = f" at {dataset['fps']} fps" if dataset.get("fps") else ""
            lines.append(f"- dataset: `{dataset.get('repo_id', 'unknown')}`" + (f" ({extra}{fps})" if extra else ""))
        for key in ("steps", "batch_size", "seed"):
            if training and training.get(key) is not None:
                lines.append(f"- {key.replace('_', ' ')}: {training[key]}")
    else:
        lines.append("Not recorded with this checkpoint.")
    if evaluation:
        overall = evaluation.get("overall", evaluation)
        env = f" in `{evaluation['env']}`" if evaluation.get("env") else ""
        success, reward = overall.get("pc_success", float("nan")), overall.get("avg_sum_reward", float("nan"))
        lines += ["", "## Evaluation", "",
                  f"`lerobot-eval`{env}: success {success:.1f}% over {overall.get('n_episodes', '?')} episodes, "
                  f"average return {reward:.2f}."]
        per_task = {k: v for k, v in evaluation.get("per_group", {}).items() if isinstance(v, dict)}
        if len(per_task) > 1:
            lines += ["", "| task | success | episodes |", "|---|---|---|",
                      *[f"| {k} | {v.get('pc_success', float('nan')):.1f}% | {v.get('n_episodes', '?')} |"
                        for k, v in per_task.items()]]
    path = repo_id or "<this folder or repo id>"
    lines += [
        "", "## Use it", "",
        "```bash", "pip install lerobot_policy_rt1", f"lerobot-eval --policy.path={path} --env.type=<env> ...", "```",
        "",
        "```python",
        "from lerobot.policies.factory import make_pre_post_processors",
        "from lerobot_rt1 import RT1Policy", "",
        f'policy = RT1Policy.from_pretrained("{path}")',
        f'pre, post = make_pre_post_processors(policy.config, pretrained_path="{path}")',
        'action = post(policy.select_action(pre(observation)))  # observation: frames (+ state) and "task"',
        "```", "",
        "## License", "",
        f"The code is Apache-2.0; this checkpoint is released under `{config.license or 'apache-2.0'}`, subject to "
        "the terms of the data it was trained on.", "",
        "## Citation", "", "```bibtex", CITATION, "```", "",
    ]
    return "\n".join(lines)


def _count_parameters(weights: Path) -> int | None:
    if not weights.is_file():
        return None
    from safetensors import safe_open

    with safe_open(str(weights), framework="pt") as f:
        return sum(math.prod(f.get_slice(key).get_shape()) for key in f.keys())


def dataset_summary(dataset_meta) -> dict | None:
    """What the card says of a ``LeRobotDatasetMetadata`` (None when there is none)."""
    if dataset_meta is None:
        return None
    return {"repo_id": getattr(dataset_meta, "repo_id", None),
            "episodes": getattr(dataset_meta, "total_episodes", None),
            "frames": getattr(dataset_meta, "total_frames", None), "fps": getattr(dataset_meta, "fps", None)}


def checkpoint_step(save_directory: Path) -> int | None:
    """The step of a ``lerobot-train`` checkpoint folder (``checkpoints/<step>/pretrained_model``)."""
    name = Path(save_directory).resolve().parent.name
    return int(name) if name.isdigit() else None


def write_for_policy(policy, save_directory: Path) -> Path:
    """The card of a policy being saved to ``save_directory`` (its step, when a ``lerobot-train`` checkpoint)."""
    step = checkpoint_step(save_directory)
    out = Path(save_directory) / "README.md"
    out.write_text(model_card(policy.config, num_parameters=sum(p.numel() for p in policy.parameters()),
                              dataset=policy.dataset, training={"steps": step} if step else None,
                              repo_id=policy.config.repo_id))
    return out


def hub_card(policy, dataset_repo_id: str, cfg=None, dataset_meta=None):
    """The ``huggingface_hub.ModelCard`` that ``push_model_to_hub`` uploads, with the run's dataset and steps."""
    from huggingface_hub import ModelCard

    dataset = {**(dataset_summary(dataset_meta) or policy.dataset or {}), "repo_id": dataset_repo_id}
    training = {"steps": cfg.steps, "batch_size": cfg.batch_size, "seed": cfg.seed} if cfg is not None else None
    return ModelCard(model_card(policy.config, num_parameters=sum(p.numel() for p in policy.parameters()),
                                dataset=dataset, training=training, repo_id=policy.config.repo_id))


def write_model_card(checkpoint: Path, eval_info: Path | None = None, env: str | None = None) -> Path:
    """(Re)write ``checkpoint/README.md`` from the files in it (config, weights, ``train_config.json``
    when present) and, optionally, a ``lerobot-eval`` ``eval_info.json``."""
    from lerobot.configs.policies import PreTrainedConfig

    checkpoint = Path(checkpoint)
    if not (checkpoint / "config.json").is_file():
        raise FileNotFoundError(f"No config.json in {checkpoint}: not a saved policy folder (pretrained_model).")
    config = PreTrainedConfig.from_pretrained(checkpoint)
    if not isinstance(config, RT1Config):
        raise ValueError(f"{checkpoint} holds a `{config.type}` policy, not RT-1.")
    dataset = training = None
    train_file = checkpoint / "train_config.json"
    if train_file.is_file():
        train = json.loads(train_file.read_text())
        dataset = {"repo_id": (train.get("dataset") or {}).get("repo_id")}
        training = {"steps": train.get("steps"), "batch_size": train.get("batch_size"), "seed": train.get("seed")}
        step_file = checkpoint.parent / "training_state/training_step.json"
        if step_file.is_file():
            training["steps"] = json.loads(step_file.read_text())["step"]
    evaluation = None
    if eval_info is not None:
        if not Path(eval_info).is_file():
            raise FileNotFoundError(f"--eval-info {eval_info}: no such file (lerobot-eval writes eval_info.json).")
        evaluation = json.loads(Path(eval_info).read_text())
        if env:
            evaluation["env"] = env
    text = model_card(config, num_parameters=_count_parameters(checkpoint / "model.safetensors"), dataset=dataset,
                      training=training, evaluation=evaluation, repo_id=config.repo_id)
    out = checkpoint / "README.md"
    out.write_text(text)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, required=True, help="a saved policy folder (pretrained_model)")
    parser.add_argument("--eval-info", type=Path, help="eval_info.json written by lerobot-eval")
    parser.add_argument("--env", help="what it was evaluated in, e.g. 'metaworld button-press-topdown-v3'")
    args = parser.parse_args()
    try:
        print(write_model_card(args.checkpoint, args.eval_info, args.env))
    except (FileNotFoundError, ValueError, json.JSONDecodeError) as e:
        parser.exit(2, f"{parser.prog}: error: {e}\n")


if __name__ == "__main__":
    main()
