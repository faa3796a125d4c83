"""Checkpoints saved by lerobot_policy_rt1 0.1: read as they are, or upgraded in place to 0.2's files.

    python -m lerobot_rt1.legacy outputs/rt1/checkpoints/last/pretrained_model

``RT1Policy.from_pretrained`` loads a 0.1 checkpoint as it is; LeRobot's own loaders read its files
directly, so for ``lerobot-eval --policy.path``, ``make_pre_post_processors(..., pretrained_path=...)`` and
``lerobot-train --resume`` the files themselves must be today's:

- ``config.json`` and the ``policy`` of ``train_config.json``: fields renamed or dropped
  (``upgrade_saved_fields``);
- ``policy_preprocessor.json``: the observation check (cameras, state size) and frame formatting (uint8,
  channel-last) steps that earlier versions lacked, so the checkpoint takes every input a new one does and
  refuses what a new one refuses.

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
        logger.warning("RT-1: %s was saved by lerobot_policy_rt1 0.1; RT1Policy loads it, but for its "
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
