"""Checkpoints saved by earlier lerobot_policy_rt1 versions: read as they are, or upgraded in place to today's
files.

    python -m lerobot_rt1.legacy outputs/rt1/checkpoints/last/pretrained_model

``RT1Policy.from_pretrained`` loads a 0.1 checkpoint as it is; LeRobot's own loaders read its files
directly, so for ``lerobot-eval --policy.path``, ``make_pre_post_processors(..., pretrained_path=...)`` and
``lerobot-train --resume`` the files themselves must be today's:

- ``config.json`` and the ``policy`` of ``train_config.json``: fields renamed or dropped
  (``upgrade_saved_fields``);
- ``policy_preprocessor.json``: the observation check (cameras, state size) and frame formatting (uint8,
  channel-last) steps that 0.1 lacked, so the checkpoint takes every input a new one does and refuses what a
  new one refuses;
- ``policy_preprocessor.json`` / ``policy_postprocessor.json`` of a policy with discrete action dims: the
  ``rt1_action_classes`` steps that carry the class indices past LeRobot's normalizer (0.1 and 0.2 kept
  them apart only by identity statistics, which ``lerobot-train`` replaces when it fine-tunes).

A folder that is already current is left untouched. Weights and normalization statistics never change.
"""

import argparse
import contextlib
import json
import logging
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from huggingface_hub.constants import CONFIG_NAME

logger = logging.getLogger(__name__)

PREPROCESSOR = "policy_preprocessor.json"
POSTPROCESSOR = "policy_postprocessor.json"

RENAMED_FIELDS = {"use_compile": "compile_model", "action_names": "action_feature_names"}
"""0.1's field name -> 0.2's."""

DROPPED_FIELDS = ("cpu_keep_freed_memory", "optimizer_fused")
"""Fields 0.1 saved that chose how the CPU computes, not what: ignored on load (fused Adam is the optimizer
preset's, the allocator an environment setting)."""


def upgrade_saved_fields(saved: dict[str, Any]) -> dict[str, Any]:
    """A saved RT-1 config (``config.json``, or the ``policy`` of ``train_config.json``) with 0.1's fields
    renamed or dropped (an empty ``action_names`` becomes an unset ``action_feature_names``)."""
    saved = dict(saved)
    for old, new in RENAMED_FIELDS.items():
        if old in saved:
            value = saved.pop(old)
            saved.setdefault(new, value)
    if saved.get("action_feature_names") == []:
        saved["action_feature_names"] = None
    for old in DROPPED_FIELDS:
        saved.pop(old, None)
    return saved


@contextlib.contextmanager
def upgraded_config_folder(pretrained_name_or_path: str | Path) -> Iterator[str | Path]:
    """``pretrained_name_or_path`` itself, or, for a local 0.1 checkpoint folder, a temporary folder holding
    its upgraded ``config.json`` (a Hub repo id is passed on as it is). A path that names no folder and is no
    repo id (``user/name``) is an error saying so, not the Hub's validation error."""
    folder = Path(pretrained_name_or_path)
    if not folder.is_dir():
        if folder.is_absolute() or folder.parts[:1] in ((".",), ("..",)) or len(folder.parts) != 2:
            raise FileNotFoundError(f"{folder}: no such folder (a saved policy folder, e.g. .../pretrained_model, "
                                    "or a Hub repo id user/name).")
        yield pretrained_name_or_path
        return
    config_file = folder / CONFIG_NAME
    if not config_file.is_file():
        raise FileNotFoundError(f"No {CONFIG_NAME} in {folder}: not a saved policy folder (pretrained_model).")
    saved = json.loads(config_file.read_text())
    upgraded = upgrade_saved_fields(saved)
    if upgraded == saved:
        yield pretrained_name_or_path
        return
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / CONFIG_NAME).write_text(json.dumps(upgraded))
        yield tmp


def warn_if_legacy(checkpoint: str | Path) -> None:
    """A warning for a 0.1 checkpoint folder, whose files LeRobot's own loaders would read as 0.1 wrote them."""
    if Path(checkpoint).is_dir() and needs_upgrade(Path(checkpoint)):
        logger.warning("RT-1: %s was saved by an earlier lerobot_policy_rt1; RT1Policy loads it, but for its "
                       "preprocessor and LeRobot's command lines run `python -m lerobot_rt1.legacy %s` once.",
                       checkpoint, checkpoint)


def _preprocessor_steps(steps: list[dict], config: dict) -> list[dict]:
    """The saved preprocessor ``steps`` with RT-1's observation check (after the rename) and frame
    formatting (after the normalizer) added where missing."""
    names = [step["registry_name"] for step in steps]
    features = config.get("input_features") or {}
    cameras = [k for k, v in features.items() if v.get("type") == "VISUAL"]
    state = features.get("observation.state")
    steps = list(steps)
    dims = list(config.get("discrete_action_dims") or [])
    if dims and "rt1_action_classes" not in names and "normalizer_processor" in names:
        keep = {"registry_name": "rt1_action_classes", "config": {"discrete_action_dims": dims, "restore": False}}
        steps.insert(names.index("normalizer_processor"), keep)
        names = [step["registry_name"] for step in steps]
    if "rt1_image_format" not in names:
        at = names.index("normalizer_processor") + 1 if "normalizer_processor" in names else len(steps)
        steps.insert(at, {"registry_name": "rt1_image_format", "config": {"cameras": cameras}})
    if "rt1_observation_check" not in names:
        at = names.index("rename_observations_processor") + 1 if "rename_observations_processor" in names else 0
        check = {"cameras": cameras, "state_dim": state["shape"][0] if state else None}
        steps.insert(at, {"registry_name": "rt1_observation_check", "config": check})
    return steps


def _postprocessor_steps(steps: list[dict], config: dict) -> list[dict]:
    """The saved postprocessor ``steps`` with the discrete classes written back after the unnormalizer."""
    names = [step.get("registry_name") for step in steps]
    dims = list(config.get("discrete_action_dims") or [])
    steps = list(steps)
    if dims and "rt1_action_classes" not in names and "unnormalizer_processor" in names:
        restore = {"registry_name": "rt1_action_classes", "config": {"discrete_action_dims": dims, "restore": True}}
        steps.insert(names.index("unnormalizer_processor") + 1, restore)
    return steps


def needs_upgrade(folder: Path) -> bool:
    """Whether ``upgrade`` would rewrite anything in ``folder``."""
    config = json.loads((folder / "config.json").read_text()) if (folder / "config.json").is_file() else {}
    if config.get("type") != "rt1":
        return False
    if upgrade_saved_fields(config) != config:
        return True
    for name, rewrite in ((PREPROCESSOR, _preprocessor_steps), (POSTPROCESSOR, _postprocessor_steps)):
        file = folder / name
        if file.is_file():
            steps = json.loads(file.read_text())["steps"]
            if rewrite(steps, config) != steps:
                return True
    return False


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
    for name, steps_of in ((PREPROCESSOR, _preprocessor_steps), (POSTPROCESSOR, _postprocessor_steps)):
        file = folder / name
        if file.is_file():
            saved = json.loads(file.read_text())
            rewrite(file, saved, {**saved, "steps": steps_of(saved["steps"], config)})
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
