"""Bring a checkpoint folder saved by an earlier version of this plugin up to today's files, in place.

    python -m lerobot_rt1.upgrade_checkpoint outputs/rt1/checkpoints/last/pretrained_model

``RT1Policy.from_pretrained`` loads such a checkpoint as it is; LeRobot's own loaders read its files
directly, so for ``lerobot-eval --policy.path``, ``make_pre_post_processors(..., pretrained_path=...)`` and
``lerobot-train --resume`` the files themselves must be today's:

- ``config.json`` and the ``policy`` of ``train_config.json``: fields renamed or dropped
  (``upgrade_saved_fields``);
- ``policy_preprocessor.json``: the observation check (cameras, state size) and frame formatting (uint8,
  channel-last) steps that earlier versions lacked, so the checkpoint takes every input a new one does and
  refuses what a new one refuses.

A folder that is already current is left untouched. Weights and normalization statistics never change.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lerobot_rt1.configuration_rt1 import upgrade_saved_fields

PREPROCESSOR = "policy_preprocessor.json"


def _preprocessor_steps(steps: list[dict], config: dict) -> list[dict]:
    """The saved preprocessor ``steps`` with RT-1's observation check (after the rename) and frame
    formatting (after the normalizer) added where missing."""
    names = [step["registry_name"] for step in steps]
    features = config.get("input_features") or {}
    cameras = [k for k, v in features.items() if v.get("type") == "VISUAL"]
    state = features.get("observation.state")
    steps = list(steps)
    if "rt1_image_format" not in names:
        at = names.index("normalizer_processor") + 1 if "normalizer_processor" in names else len(steps)
        steps.insert(at, {"registry_name": "rt1_image_format", "config": {"cameras": cameras}})
    if "rt1_observation_check" not in names:
        at = names.index("rename_observations_processor") + 1 if "rename_observations_processor" in names else 0
        check = {"cameras": cameras, "state_dim": state["shape"][0] if state else None}
        steps.insert(at, {"registry_name": "rt1_observation_check", "config": check})
    return steps


def needs_upgrade(folder: Path) -> bool:
    """Whether ``upgrade`` would rewrite anything in ``folder``."""
    config = json.loads((folder / "config.json").read_text()) if (folder / "config.json").is_file() else {}
    if config.get("type") != "rt1":
        return False
    if upgrade_saved_fields(config) != config:
        return True
    pre_file = folder / PREPROCESSOR
    return pre_file.is_file() and _preprocessor_steps(json.loads(pre_file.read_text())["steps"], config) != (
        json.loads(pre_file.read_text())["steps"])


def upgrade(folder: Path) -> list[str]:
    """Upgrade the checkpoint ``folder`` (a ``pretrained_model``) in place; returns the files it rewrote."""
    folder = Path(folder)
    config_file = folder / "config.json"
    if not config_file.is_file():
        raise FileNotFoundError(f"No config.json in {folder}: not a saved policy folder (pretrained_model).")
    config = json.loads(config_file.read_text())
    if config.get("type") != "rt1":
        raise ValueError(f"{folder} holds a `{config.get('type')}` policy, not RT-1.")
    changed = []

    def rewrite(path: Path, old: dict, new: dict) -> None:
        if new != old:
            path.write_text(json.dumps(new, indent=4))
            changed.append(path.name)

    rewrite(config_file, config, upgrade_saved_fields(config))
    train_file = folder / "train_config.json"
    if train_file.is_file():
        train = json.loads(train_file.read_text())
        if isinstance(train.get("policy"), dict):
            rewrite(train_file, train, {**train, "policy": upgrade_saved_fields(train["policy"])})
    pre_file = folder / PREPROCESSOR
    if pre_file.is_file():
        pre = json.loads(pre_file.read_text())
        rewrite(pre_file, pre, {**pre, "steps": _preprocessor_steps(pre["steps"], config)})
    return changed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", type=Path, help="a saved policy folder (pretrained_model)")
    args = parser.parse_args()
    try:
        changed = upgrade(args.checkpoint)
    except (FileNotFoundError, ValueError, json.JSONDecodeError) as e:
        parser.exit(2, f"{parser.prog}: error: {e}\n")
    print(f"{args.checkpoint}: rewrote {', '.join(changed)}" if changed else f"{args.checkpoint}: already current")


if __name__ == "__main__":
    main()
