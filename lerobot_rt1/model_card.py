"""RT-1's part of a checkpoint's model card: its inputs and outputs, how it differs from a new RT-1, and its
evaluation.

``push_to_hub`` uploads LeRobot's card (``PreTrainedPolicy.generate_model_card``: dataset, fps, tasks,
training steps) with this section added. ``python -m lerobot_rt1.model_card --checkpoint DIR
[--eval-info eval_info.json --env "..."]`` writes a checkpoint folder's ``README.md`` for an upload by hand:
Hub metadata (``huggingface_hub.ModelCardData``, with ``lerobot-eval``'s success rate as an ``EvalResult``),
this section and the evaluation. Offline: nothing here touches the network.
"""

import argparse
import dataclasses
import json
from pathlib import Path

from huggingface_hub import EvalResult, ModelCard, ModelCardData

from lerobot_rt1.configuration_rt1 import RT1Config

# Fields that describe the run or the machine, not the model.
_NOT_ARCHITECTURE = {"input_features", "output_features", "device", "push_to_hub", "repo_id", "private", "tags",
                     "license", "pretrained_path", "pretrained_revision", "use_peft", "dataset_fps", "dataset_tasks",
                     "action_feature_names", "base_checkpoint", "base_kept", "base_fresh"}

CITATION = """@article{brohan2022rt1,
  title   = {RT-1: Robotics Transformer for Real-World Control at Scale},
  author  = {Brohan, Anthony and others},
  journal = {arXiv preprint arXiv:2212.06817},
  year    = {2022}
}"""


def differences_from_default(config: RT1Config) -> list[tuple[str, object, object]]:
    """(field, this config's value, ``RT1Config()``'s) for every model field that differs."""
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


def rt1_section(config: RT1Config, evaluation: dict | None = None) -> str:
    """Markdown: what RT-1 is, this checkpoint's inputs and outputs, the fields that differ from a new
    ``RT1Config`` (what ``--policy.type=rt1`` starts from) and, with ``evaluation`` (a ``lerobot-eval``
    ``eval_info.json``, with an optional ``env`` label), its results."""
    cameras = ", ".join(f"`{k}` {tuple(v.shape)}" for k, v in config.image_features.items()) or "none"
    state = f"`observation.state` {tuple(config.robot_state_feature.shape)}" if config.use_state else "not used"
    instruction = "the `task` string" if config.instruction_key is None else f"`{config.instruction_key}`"
    lines = [
        "## RT-1", "",
        "Robotics Transformer 1 (Brohan et al. 2022, [arXiv:2212.06817](https://arxiv.org/abs/2212.06817)) through "
        "the `lerobot_policy_rt1` plugin for LeRobot (install it from its source, `pip install -e .` in a clone; "
        "then `RT1Policy.from_pretrained`, `lerobot-eval --policy.path=...`). Each camera frame goes through a "
        "FiLM-EfficientNet conditioned on the instruction (Universal Sentence Encoder, 512-d), TokenLearner "
        f"compresses it to a few tokens, and a decoder-only transformer over {config.n_obs_steps} frames predicts "
        f"one of {config.num_bins} tokens per action dimension.", "",
        f"- cameras: {cameras}, resized to {tuple(config.image_size)}",
        f"- instruction: {instruction}",
        f"- state: {state}",
        f"- action: {config.action_dim}-d, {config.num_bins} bins per dimension ({config.action_binning} binning)",
        "",
    ]
    if config.base_checkpoint:
        lines += [f"Fine-tuned from `{config.base_checkpoint}` onto this data's layout: kept "
                  f"{', '.join(config.base_kept)}; initialised fresh: {', '.join(config.base_fresh)}.", ""]
    diffs = differences_from_default(config)
    if diffs:
        lines += ["Fields that differ from a new policy's (`RT1Config()`, what `--policy.type=rt1` starts from; "
                  "docs/fidelity.md of the plugin says where those defaults follow the paper or Google's code):", "",
                  "| field | this checkpoint | `RT1Config()` |", "|---|---|---|",
                  *[f"| `{name}` | {_value(mine)} | {_value(theirs)} |" for name, mine, theirs in diffs]]
    else:
        lines.append("A new policy's configuration (`RT1Config()`), unchanged.")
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
    lines += ["", "```bibtex", CITATION, "```", ""]
    return "\n".join(lines)


def model_card(config: RT1Config, title: str, intro: str = "", dataset: str | None = None,
               evaluation: dict | None = None) -> ModelCard:
    """A Hub model card: metadata (``ModelCardData``; ``lerobot-eval``'s success rate as an ``EvalResult``),
    ``title``, ``intro`` and the RT-1 section."""
    eval_results = None
    if evaluation and "pc_success" in evaluation.get("overall", evaluation):
        env = evaluation.get("env") or "simulation"
        eval_results = [EvalResult(task_type="robotics", dataset_type=env, dataset_name=env, metric_type="success",
                                   metric_name="success rate (%)",
                                   metric_value=float(evaluation.get("overall", evaluation)["pc_success"]))]
    data = ModelCardData(license=config.license or "apache-2.0", library_name="lerobot", pipeline_tag="robotics",
                         tags=list(dict.fromkeys(["robotics", "lerobot", "rt1", *(config.tags or [])])),
                         datasets=[dataset] if dataset else None, model_name="rt1", eval_results=eval_results)
    body = "\n".join([f"# {title}", "", *([intro, ""] if intro else []), rt1_section(config, evaluation)])
    return ModelCard(f"---\n{data.to_yaml()}\n---\n\n{body}")


def write_model_card(checkpoint: Path, eval_info: Path | None = None, env: str | None = None) -> Path:
    """Write ``checkpoint/README.md``: Hub metadata (the dataset from ``train_config.json`` when present), the
    RT-1 section and, optionally, a ``lerobot-eval`` ``eval_info.json``."""
    checkpoint = Path(checkpoint)
    config = RT1Config.from_pretrained(checkpoint)
    train_file = checkpoint / "train_config.json"
    dataset = (json.loads(train_file.read_text()).get("dataset") or {}).get("repo_id") if train_file.is_file() else None
    evaluation = None
    if eval_info is not None:
        if not Path(eval_info).is_file():
            raise FileNotFoundError(f"--eval-info {eval_info}: no such file (lerobot-eval writes eval_info.json).")
        evaluation = {**json.loads(Path(eval_info).read_text()), **({"env": env} if env else {})}
    out = checkpoint / "README.md"
    model_card(config, "RT-1 policy for LeRobot", dataset=dataset, evaluation=evaluation).save(out)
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
