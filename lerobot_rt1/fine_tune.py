"""Fine-tuning an RT-1 checkpoint (one of Google's, converted, or any other) on data of another layout.

``lerobot-train --policy.path=<checkpoint>`` on a dataset whose cameras, action size, action names or
instruction source differ from the checkpoint's makes a new policy for the dataset's layout and starts it
from every pretrained tensor that still means the same thing:

- kept: the FiLM-EfficientNet, TokenLearner, the transformer's input projection, layers and output head
  (none of them depends on the layout), the position rows of the image tokens of every camera the
  checkpoint also had (same name first, then in order), of the state token, and of the action slots of the
  dims that ``RT1Config.action_name_map`` maps onto the checkpoint's action names or that have one of them;
- fresh (the new policy's own initialisation): the position rows of new cameras and of unmapped action
  dims, the state projection of a state the checkpoint did not take.

The new policy's preprocessor is built for the dataset (its statistics, cameras and actions), so the
policy's config no longer points at the checkpoint (``pretrained_path`` None); ``base_checkpoint``,
``base_kept`` and ``base_fresh`` record where it came from, and one log line says what was kept.

Position rows, per history frame t: ``[camera 0 tokens, ..., camera K-1 tokens, state token?, action
slots A]``, one row per token, ``t * (N + A)`` onward (``RT1.readout_index``).
"""

import logging
from pathlib import Path

import torch
from huggingface_hub import hf_hub_download
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.utils.constants import ACTION
from lerobot.utils.feature_utils import dataset_to_policy_features
from safetensors.torch import load_file

from lerobot_rt1.configuration_rt1 import RT1Config

logger = logging.getLogger(__name__)

POSITION = "model.transformer.position.weight"
PACKAGED_EMBEDDER = "use_multilingual_v3"


def dataset_layout(dataset_meta) -> tuple[dict[str, PolicyFeature], list[str] | None]:
    """The dataset's LeRobot features (cameras, state, action, ...) and its action names (None: unnamed)."""
    features = dataset_to_policy_features(dataset_meta.features)
    names = dataset_meta.features.get(ACTION, {}).get("names")
    if isinstance(names, dict):  # LeRobot's {"motors": [...]} form
        names = next(iter(names.values()), None)
    return features, (list(names) if names else None)


def layout_changes(saved: RT1Config, features: dict[str, PolicyFeature], names: list[str] | None) -> list[str]:
    """What differs between the checkpoint's layout and the dataset's (empty: the same layout)."""
    changes = []
    inputs = {k for k, f in features.items() if f.type is not FeatureType.ACTION}
    if set(saved.input_features) != inputs:
        changes.append(f"inputs {sorted(saved.input_features)} -> {sorted(inputs)}")
    action = features.get(ACTION)
    if action is None:
        raise ValueError(f"The dataset has no `{ACTION}` feature; its features are {sorted(features)}.")
    if action.shape[0] != saved.action_dim:
        changes.append(f"a {saved.action_dim}-d action -> {action.shape[0]}-d")
    elif names and saved.action_feature_names and list(names) != list(saved.action_feature_names):
        changes.append(f"action names {saved.action_feature_names} -> {list(names)}")
    return changes


def _mapped_dims(config: RT1Config, saved: RT1Config, names: list[str] | None) -> dict[int, int]:
    """``{dataset action dim: checkpoint action dim}``: ``config.action_name_map`` (checked), and every other
    dataset action named as one of the checkpoint's (the same name, the same meaning)."""
    theirs = list(saved.action_feature_names or [])
    mapping = dict(config.action_name_map or {})
    for name in names or []:
        if name in theirs and name not in mapping and name not in mapping.values():
            mapping[name] = name
    if not mapping:
        return {}
    if not names:
        raise ValueError("`action_name_map` maps dataset action names, but the dataset's `action` has no names.")
    if not theirs:
        raise ValueError("`action_name_map` maps onto the checkpoint's action names, but the checkpoint has "
                         "none (`action_feature_names`).")
    unknown = [k for k in mapping if k not in names]
    if unknown:
        raise ValueError(f"`action_name_map` names dataset actions {unknown}; the dataset's are {names}.")
    missing = [v for v in mapping.values() if v not in theirs]
    if missing:
        raise ValueError(f"`action_name_map` maps onto {missing}, not the checkpoint's action names {theirs}.")
    values = list(mapping.values())
    twice = sorted({v for v in values if values.count(v) > 1})
    if twice:
        raise ValueError(f"`action_name_map` maps several dataset actions onto {twice}; map each at most once.")
    return {names.index(k): theirs.index(v) for k, v in mapping.items()}


def _token_order(config: RT1Config) -> list[int]:
    return list(config.action_token_order) or list(range(config.action_dim))


def adapt_config(config: RT1Config, saved: RT1Config, features: dict[str, PolicyFeature],
                 names: list[str] | None, source: str = "the checkpoint") -> dict[int, int]:
    """Turn ``config`` (the checkpoint's, with the command line's changes) into the dataset's layout, in place;
    returns the action-dim map. Fields the command line changed from the checkpoint's are kept as given."""
    mapped = _mapped_dims(config, saved, names)
    config.input_features = {k: f for k, f in features.items() if f.type is not FeatureType.ACTION}
    config.output_features = {ACTION: features[ACTION]}
    config.action_feature_names = list(names) if names else None
    if config.instruction_key is not None and config.instruction_key not in features:
        config.instruction_key = None  # the dataset's `task` strings
        if config.instruction_embedder == "tfhub" and not config.instruction_embedder_path:
            logger.warning(
                "RT-1: %s was trained on instruction vectors of a TF-Hub encoder (Google's: Universal Sentence "
                "Encoder large v5); no encoder folder is given (--policy.instruction_embedder_path), so the "
                "dataset's `task` strings are embedded with the packaged USE multilingual v3, another instruction "
                "space: FiLM re-learns it during fine-tuning.", source)
            config.instruction_embedder = PACKAGED_EMBEDDER
    if list(config.discrete_action_dims) == list(saved.discrete_action_dims):
        inverse = {theirs: ours for ours, theirs in mapped.items()}
        kept = [(inverse[d], k) for d, k in zip(saved.discrete_action_dims, saved.discrete_action_classes, strict=True)
                if d in inverse]
        config.discrete_action_dims = [d for d, _ in kept]
        config.discrete_action_classes = [k for _, k in kept]
    if list(config.action_token_order) == list(saved.action_token_order):
        # mapped dims in the checkpoint's token order, so that their slots sit as they were; the rest after
        theirs = _token_order(saved)
        order = sorted(mapped, key=lambda ours: theirs.index(mapped[ours]))
        order += [d for d in range(features[ACTION].shape[0]) if d not in mapped]
        config.action_token_order = [] if order == list(range(len(order))) else order
    return mapped


def _frame_rows(config: RT1Config, cameras: dict[str, int]) -> dict[tuple, int]:
    """{(kind, key, index): offset in a frame} of one frame's tokens: ("camera", name, j), ("state", 0, 0),
    ("slot", action dim, 0)."""
    rows, per_camera = {}, config.tokens_per_image
    for name, k in cameras.items():
        for j in range(per_camera):
            rows[("camera", name, j)] = k * per_camera + j
    if config.use_state:
        rows[("state", 0, 0)] = len(cameras) * per_camera
    for s, dim in enumerate(_token_order(config)):
        rows[("slot", dim, 0)] = config.tokens_per_frame + s
    return rows


def camera_pairs(config: RT1Config, saved: RT1Config) -> dict[str, str]:
    """{camera: the checkpoint's camera whose image-token positions it takes}: the same name first, then the
    others in order; a camera beyond the checkpoint's count is not in it."""
    ours, theirs = list(config.image_features), list(saved.image_features)
    pairs = {name: name for name in ours if name in theirs}
    left = [name for name in theirs if name not in pairs.values()]
    for name in ours:
        if name not in pairs and left:
            pairs[name] = left.pop(0)
    return pairs


def position_rows(config: RT1Config, saved: RT1Config, mapped: dict[int, int]) -> dict[int, int]:
    """{row of the new position table: row of the checkpoint's} for every token that carries over."""
    pairs = camera_pairs(config, saved)
    new = _frame_rows(config, {name: k for k, name in enumerate(config.image_features)})
    old = _frame_rows(saved, {name: k for k, name in enumerate(saved.image_features)})
    step_new, step_old = config.tokens_per_frame + config.action_dim, saved.tokens_per_frame + saved.action_dim
    rows = {}
    for (kind, key, j), offset in new.items():
        if kind == "camera":
            source = ("camera", pairs.get(key), j)
        elif kind == "slot":
            source = ("slot", mapped[key], 0) if key in mapped else None
        else:
            source = ("state", 0, 0)
        if source in old:
            for t in range(min(config.n_obs_steps, saved.n_obs_steps)):
                rows[t * step_new + offset] = t * step_old + old[source]
    return rows


def _checkpoint_weights(path: str | Path, hub: dict) -> dict[str, torch.Tensor]:
    folder = Path(path)
    file = folder / "model.safetensors" if folder.is_dir() else Path(
        hf_hub_download(repo_id=str(path), filename="model.safetensors", **hub))
    if not file.is_file():
        raise FileNotFoundError(f"{file} not found: the checkpoint {path} has no model.safetensors.")
    return load_file(str(file))


def adapt_weights(model: torch.nn.Module, weights: dict[str, torch.Tensor], config: RT1Config, saved: RT1Config,
                  mapped: dict[int, int]) -> tuple[list[str], list[str]]:
    """Load every tensor of ``weights`` that carries over into ``model`` (the new policy, freshly initialised);
    returns (kept, fresh) descriptions."""
    state = model.state_dict()
    kept_count, fresh = 0, []
    for key, tensor in state.items():
        if key == POSITION:
            continue
        if key in weights and weights[key].shape == tensor.shape:
            tensor.copy_(weights[key])
            kept_count += 1
        else:
            fresh.append(key)
    rows = position_rows(config, saved, mapped)
    table = state[POSITION]
    if rows:
        index_new, index_old = torch.tensor(list(rows)), torch.tensor(list(rows.values()))
        table[index_new] = weights[POSITION][index_old].to(table)
    model.load_state_dict(state)
    names = config.action_feature_names or [str(d) for d in range(config.action_dim)]
    pairs = camera_pairs(config, saved)
    kept = [f"{kept_count} tensors (FiLM-EfficientNet, TokenLearner, transformer layers and head)",
            f"{len(rows)} of {table.shape[0]} position rows: image tokens of "
            + ", ".join(f"{ours} (as {theirs})" if ours != theirs else ours for ours, theirs in pairs.items())]
    if config.use_state and saved.use_state:
        kept[-1] += ", the state token"
    if mapped:
        kept[-1] += ", action slots of " + ", ".join(f"{names[d]} (as {saved.action_feature_names[j]})"
                                                     for d, j in sorted(mapped.items()))
    fresh_parts = [f"{table.shape[0] - len(rows)} position rows"]
    new_cameras = [c for c in config.image_features if c not in pairs]
    if new_cameras:
        fresh_parts[-1] += f": image tokens of {', '.join(new_cameras)}"
    unmapped = [names[d] for d in range(config.action_dim) if d not in mapped]
    if unmapped:
        fresh_parts[-1] += (": " if not new_cameras else ", ") + f"action slots of {', '.join(unmapped)}"
    if config.use_state and not saved.use_state:
        fresh_parts[-1] += ", the state token"
    fresh_parts += fresh
    return kept, fresh_parts


def fine_tune_onto(policy_cls, path: str | Path, saved: RT1Config, config: RT1Config, dataset_meta,
                   features: dict[str, PolicyFeature], names: list[str] | None, changes: list[str],
                   hub: dict):
    """A new ``policy_cls`` for the dataset's layout, started from the checkpoint at ``path``."""
    mapped = adapt_config(config, saved, features, names, str(path))
    policy = policy_cls(config, dataset_meta=dataset_meta, backbone_weights=False)
    kept, fresh = adapt_weights(policy, _checkpoint_weights(path, hub), config, saved, mapped)
    config.base_checkpoint, config.base_kept, config.base_fresh = str(path), kept, fresh
    config.pretrained_path = None  # the dataset's own preprocessor, built by lerobot-train
    logger.info("RT-1: fine-tuning %s onto this dataset's layout (%s): kept %s; initialised fresh: %s.",
                path, "; ".join(changes), ", ".join(kept), ", ".join(fresh))
    policy.to(config.device)
    policy.eval()
    return policy


__all__ = ["adapt_config", "adapt_weights", "camera_pairs", "dataset_layout", "fine_tune_onto", "layout_changes",
           "position_rows"]
