"""Google's RT-1 checkpoints as LeRobot RT-1 policies.

    python -m lerobot_rt1.google.convert SOURCE OUTPUT_DIR

``SOURCE`` is an official ``tf.train.Checkpoint`` (a prefix such as ``.../ckpt-424760``, its ``.index`` file,
or a folder holding one, as ``trained_checkpoints/rt1main`` of google-research/robotics_transformer after
``git lfs pull``). No TensorFlow is needed. ``OUTPUT_DIR`` becomes a checkpoint folder like the one
``lerobot-train`` saves (``config.json``, ``model.safetensors``, the pre- and postprocessor, ``README.md``):
``RT1Policy.from_pretrained``, ``make_pre_post_processors(..., pretrained_path=...)`` and
``lerobot-eval --policy.path`` load it.

The converted policy acts as the official network does (``tests/parity/``): Keras' BatchNorm epsilon, the
checkpoint's own input normalisation, a history that grows from the first frame (the official zero state),
the official action binning over the released spec's bounds, ``terminate_episode`` as a 3-way class and
the tokens in the order of ``ACTION_ORDER``.

Observation: ``observation.images.image`` (any size; the released policies saw 256 x 320 frames, resized to
300 x 300 as the official code does) and ``observation.natural_language_embedding``, the instruction's 512-d
Universal Sentence Encoder *large v5* vector (or a ``task`` string with ``--policy.instruction_embedder=tfhub
--policy.instruction_embedder_path=<USE-large folder>``). Action: the released spec flattened, 11 numbers
(``ACTION_NAMES``): world_vector (3), rotation_delta (3), gripper_closedness_action (1),
base_displacement_vertical_rotation (1), base_displacement_vector (2), terminate_episode (1, its class).
"""

import argparse
import math
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from lerobot.configs import NormalizationMode
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.utils.constants import ACTION

from lerobot_rt1.configuration_rt1 import IMAGENET_STD, RT1Config
from lerobot_rt1.google.checkpoint import TFCheckpoint
from lerobot_rt1.google.policy_specs import spec_bounds
from lerobot_rt1.google.weights import BACKBONE, NET, check_shapes, convert, weight_map

CAMERA = "observation.images.image"
INSTRUCTION = "observation.natural_language_embedding"

# The released policies' action spec (``policy_specs.pbtxt``): name -> (size, low, high); terminate_episode
# is a 3-way class (the official spec: a one-hot int32 (3,)), one number here.
ACTION_SPEC = {
    "world_vector": (3, -1.0, 1.0),
    "rotation_delta": (3, -math.pi / 2, math.pi / 2),
    "gripper_closedness_action": (1, -1.0, 1.0),
    "base_displacement_vertical_rotation": (1, -math.pi, math.pi),
    "base_displacement_vector": (2, -1.0, 1.0),
    "terminate_episode": (1, 0.0, 2.0),
}
TERMINATE_CLASSES = 3
ACTION_NAMES = [f"{name}.{i}" if size > 1 else name for name, (size, _, _) in ACTION_SPEC.items() for i in range(size)]
# The token order of the RT-1 tokenizer in google-deepmind/open_x_embodiment (models/rt1.py); the official
# repository leaves its gin macro ACTION_ORDER unset.
ACTION_ORDER = ("terminate_episode", "world_vector", "rotation_delta", "gripper_closedness_action",
                "base_displacement_vertical_rotation", "base_displacement_vector")
KERAS_BATCH_NORM_EPS = 1e-3
RT1_CONTROL_HZ = 3.0  # the released policies' control rate and their data's fps (consecutive history frames)


def action_dims(name: str) -> list[int]:
    """The indices of the spec entry ``name`` in the flattened 11-d action."""
    start = 0
    for key, (size, _, _) in ACTION_SPEC.items():
        if key == name:
            return list(range(start, start + size))
        start += size
    raise ValueError(f"{name!r} is not in the action spec {list(ACTION_SPEC)}")


def token_order(order: tuple[str, ...] | list[str]) -> list[int]:
    """``action_token_order`` for ``order`` (a permutation of the spec's names): the action dim of each token."""
    if sorted(order) != sorted(ACTION_SPEC):
        raise ValueError(f"the action order must name each of {list(ACTION_SPEC)} once, got {list(order)}")
    return [dim for name in order for dim in action_dims(name)]


def action_bounds(spec: dict[str, tuple[int, float, float]] = ACTION_SPEC) -> dict[str, np.ndarray]:
    """The action statistics the preprocessor normalizes with: each dim's spec bounds as min / max."""
    low = np.array([lo for size, lo, _ in spec.values() for _ in range(size)], dtype=np.float32)
    high = np.array([hi for size, _, hi in spec.values() for _ in range(size)], dtype=np.float32)
    return {"min": low, "max": high}


def released_spec(spec: dict[str, tuple[int, float, float]], source: str) -> dict[str, tuple[int, float, float]]:
    """``ACTION_SPEC`` with the bounds of ``spec`` (read from a checkpoint's ``policy_specs.pbtxt``), after
    checking it has the released entries and sizes (terminate_episode: 3 classes, 0..1 one-hot)."""
    if set(spec) != set(ACTION_SPEC):
        raise ValueError(f"{source}: its action spec has {sorted(spec)}; the converter knows RT-1's "
                         f"{sorted(ACTION_SPEC)}")
    out = {}
    for name, (size, low, high) in ACTION_SPEC.items():
        their_size, their_low, their_high = spec[name]
        expected = TERMINATE_CLASSES if name == "terminate_episode" else size
        if their_size != expected:
            raise ValueError(f"{source}: action {name!r} has {their_size} dims; RT-1's has {expected}")
        out[name] = (size, low, high) if name == "terminate_episode" else (size, their_low, their_high)
    return out


def official_config(shapes: dict[str, tuple[int, ...]], normalization: tuple[np.ndarray, np.ndarray],
                    order: tuple[str, ...] | list[str] = ACTION_ORDER, embedder_path: str | None = None) -> RT1Config:
    """The ``RT1Config`` of an official checkpoint, its sizes read from the tensor ``shapes`` (name -> shape)
    and its input normalisation from ``normalization`` (the Keras Normalization layer's mean and variance);
    ``embedder_path``: a local TF-Hub USE-large folder to embed ``task`` strings with (else vectors only)."""
    transformer = NET + "_transformer/"
    for name in (transformer + "_position_emb/kernel", transformer + "_token_emb/kernel",
                 transformer + "_output_tokens/kernel", transformer + "_layers/0/mha1/_query_dense/kernel",
                 NET + "_image_tokenizer/_token_learner/mlp/_output_layer/kernel"):
        if name not in shapes:
            raise ValueError(f"not an RT-1 checkpoint: it has no {name}")
    num_layers = 1 + max(int(n.split("_layers/")[1].split("/")[0]) for n in shapes if "_transformer/_layers/" in n)
    positions, dim_model = shapes[transformer + "_position_emb/kernel"]
    token_dim = shapes[transformer + "_token_emb/kernel"][0]
    _, num_heads, head_dim = shapes[transformer + "_layers/0/mha1/_query_dense/kernel"]
    num_bins = shapes[transformer + "_output_tokens/kernel"][1]
    learner_hidden, image_tokens = shapes[NET + "_image_tokenizer/_token_learner/mlp/_output_layer/kernel"]
    ff_out = shapes[transformer + "_layers/0/ff/kernel"][1]
    action_dim = len(ACTION_NAMES)
    if positions % (image_tokens + action_dim) or ff_out != dim_model:
        raise ValueError(f"{positions} positions do not divide into frames of {image_tokens} image tokens and "
                         f"{action_dim} action tokens, or the feed-forward is {ff_out}-wide under a {dim_model}-wide "
                         "transformer: not the released RT-1 layout")
    mean, variance = (np.asarray(x, dtype=np.float64) for x in normalization)
    # Keras' EfficientNet: Rescaling(1/255) after x255, Normalization (x - mean) / sqrt(variance), then a
    # further Rescaling by 1 / sqrt(ImageNet's std) (kept in the graph for ImageNet weights).
    std = np.maximum(np.sqrt(variance), 1e-7) * np.sqrt(np.asarray(IMAGENET_STD))
    terminate = action_dims("terminate_episode")
    return RT1Config(
        device="cpu",
        input_features={CAMERA: PolicyFeature(FeatureType.VISUAL, (3, 256, 320)),
                        INSTRUCTION: PolicyFeature(FeatureType.LANGUAGE, (512,))},
        output_features={ACTION: PolicyFeature(FeatureType.ACTION, (action_dim,))},
        normalization_mapping={"VISUAL": NormalizationMode.IDENTITY, "STATE": NormalizationMode.MIN_MAX,
                               "ACTION": NormalizationMode.MIN_MAX},
        n_obs_steps=positions // (image_tokens + action_dim),
        dataset_fps=RT1_CONTROL_HZ,
        history_warmup="grow",
        frame_preprocessing="resize_with_pad",
        instruction_key=INSTRUCTION,
        instruction_embedder="tfhub",
        instruction_embedder_path=embedder_path,
        pretrained_backbone_weights=None,
        image_mean=tuple(float(x) for x in mean),
        image_std=tuple(float(x) for x in std),
        batch_norm_eps=KERAS_BATCH_NORM_EPS,
        num_image_tokens=image_tokens,
        token_learner_hidden_dim=learner_hidden,
        dim_model=dim_model,
        image_token_dim=None if token_dim == dim_model else token_dim,
        num_layers=num_layers,
        num_heads=num_heads,
        head_dim=head_dim,
        feed_forward="linear",
        dim_feedforward=dim_model,
        num_bins=num_bins,
        action_binning="rt1_official",
        discrete_action_dims=terminate,
        discrete_action_classes=[TERMINATE_CLASSES],
        discrete_action_decoding="rt1_official",
        action_token_order=token_order(order),
        action_feature_names=list(ACTION_NAMES),
    )


def build_policy(read, shapes: dict[str, tuple[int, ...]], order: tuple[str, ...] | list[str] = ACTION_ORDER,
                 embedder_path: str | None = None):
    """An ``RT1Policy`` holding the official weights: ``read(name)`` gives an official tensor as a numpy array,
    ``shapes`` lists them all (name -> shape). Every network tensor is used but those ``weights`` names
    unused; a checkpoint that does not fit raises one line naming the tensor."""
    from lerobot_rt1.modeling_rt1 import RT1Policy

    normalization = (read(BACKBONE + "0/mean"), read(BACKBONE + "0/variance"))
    config = official_config(shapes, normalization, order, embedder_path)
    policy = RT1Policy(config, backbone_weights=False)
    state = policy.state_dict()
    maps = weight_map(policy.model)
    check_shapes(maps, shapes, state)
    weights = convert(read, policy.model)
    missing, unexpected = policy.load_state_dict(weights, strict=False)
    left = [k for k in missing if not k.endswith("num_batches_tracked")]
    if left or unexpected:
        raise RuntimeError(f"conversion left {left[:3]} unset and made {unexpected[:3]} that the policy lacks")
    return policy.eval()


def save(policy, output_dir: Path, source: str, spec: dict[str, tuple[int, float, float]] = ACTION_SPEC,
         spec_source: str = "the released RT-1 spec") -> Path:
    """Write ``policy`` with its pre- and postprocessor (actions normalized with the bounds of ``spec``) and a
    model card naming ``source`` into ``output_dir``."""
    from lerobot_rt1.model_card import model_card
    from lerobot_rt1.processor_rt1 import make_rt1_pre_post_processors

    output_dir = Path(output_dir)
    policy.save_pretrained(output_dir)
    stats = {ACTION: {k: torch.from_numpy(v) for k, v in action_bounds(spec).items()}}
    preprocessor, postprocessor = make_rt1_pre_post_processors(policy.config, dataset_stats=stats)
    preprocessor.save_pretrained(output_dir)
    postprocessor.save_pretrained(output_dir)
    order = [ACTION_NAMES[d] for d in policy.config.action_token_order]
    intro = "\n".join([
        f"Converted from Google's official RT-1 checkpoint `{source}` (google-research/robotics_transformer, "
        "Apache-2.0) by `python -m lerobot_rt1.google.convert`. It acts as the official TensorFlow network does.",
        "",
        "- observation: `observation.images.image` (RGB; the released policies saw 256x320 frames) and "
        "`observation.natural_language_embedding`, the instruction's Universal Sentence Encoder large v5 vector "
        "(512-d)",
        f"- action ({len(ACTION_NAMES)} numbers): {', '.join(ACTION_NAMES)}; `terminate_episode` is a class "
        "index (0..2)",
        f"- action tokens are emitted in the order {', '.join(order)}",
        "- action bounds (from " + spec_source + "): " + ", ".join(
            f"{name} [{low:g}, {high:g}]" for name, (_, low, high) in spec.items() if name != "terminate_episode"),
        "- the official settings this needs (Keras' BatchNorm epsilon, the checkpoint's input normalisation, a "
        "history that grows from the first frame, the official binning and token order) are listed below as "
        "differences from a new `RT1Config`"])
    model_card(policy.config, "RT-1 (Google's weights) for LeRobot", intro).save(output_dir / "README.md")
    return output_dir


def _is_network(children: set[str]) -> bool:
    """The official ``TransformerNetwork`` among the objects of a checkpoint's graph."""
    return {"_image_tokenizer", "_transformer"} <= children


_SAVEDMODEL_ALIASES = {"variables", "trainable_variables", "non_trainable_variables", "regularization_losses",
                       "keras_api", "layer_metrics", "adapt_mean", "adapt_variance"}


def _savedmodel_alias(name: str) -> bool:
    """Children a SavedModel's object graph adds beside a ``tf.train.Checkpoint``'s: Keras' variable lists and
    API objects, every layer again as ``layer-K``, a Normalization's ``adapt_*`` names of its mean / variance."""
    return name in _SAVEDMODEL_ALIASES or re.fullmatch(r"layer-\d+", name) is not None


def open_official(source: str | Path) -> tuple[Callable[[str], np.ndarray], dict[str, tuple[int, ...]]]:
    """``read(name)`` and ``{name: shape}`` of an official checkpoint's network tensors, named as in the
    released ``tf.train.Checkpoint`` bundles (``agent/_actor_network/...``).

    ``source``: a ``tf.train.Checkpoint`` (prefix, ``.index`` file or folder), or a TF SavedModel folder
    (``saved_model.pb`` + ``variables/``; a tf_agents policy keeps its variables there as
    ``model_variables/N``: they are named by their path below the network in the bundle's object graph)."""
    source = Path(source)
    if source.is_dir() and not any(source.glob("*.index")) and (source / "variables" / "variables.index").is_file():
        checkpoint = TFCheckpoint(source / "variables" / "variables")
    else:  # (the official trained_checkpoints/ folders hold both: their tf.train.Checkpoint is read)
        checkpoint = TFCheckpoint(source)
    variables = checkpoint.variables()
    if any(name.startswith(NET) for name in variables):
        names = {name: name for name in variables if name.startswith(NET)}
    else:
        names = {NET + path: key for path, key in checkpoint.object_paths(_is_network, _savedmodel_alias).items()}
    return (lambda name: checkpoint.read(names[name])), {name: variables[key].shape for name, key in names.items()}


def convert_checkpoint(source: str | Path, output_dir: str | Path,
                       order: tuple[str, ...] | list[str] = ACTION_ORDER, embedder_path: str | None = None) -> Path:
    """Read the official checkpoint ``source`` (``open_official``) and write the policy folder ``output_dir``."""
    read, shapes = open_official(source)
    policy = build_policy(read, shapes, order, embedder_path)
    folder = Path(source) if Path(source).is_dir() else Path(source).parent
    spec, spec_source = ACTION_SPEC, "the released RT-1 spec (no policy_specs.pbtxt beside the checkpoint)"
    if (folder / "policy_specs.pbtxt").is_file():
        spec = released_spec(spec_bounds(folder / "policy_specs.pbtxt"), str(folder / "policy_specs.pbtxt"))
        spec_source = "its policy_specs.pbtxt"
    return save(policy, Path(output_dir), Path(source).name, spec, spec_source)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("source", type=Path, help="a tf.train.Checkpoint: its prefix, .index file or folder")
    parser.add_argument("output_dir", type=Path, help="the policy folder to write")
    parser.add_argument("--action-order", nargs="+", default=list(ACTION_ORDER), metavar="NAME",
                        help="the checkpoint's token order (its ACTION_ORDER gin macro); default: "
                        + " ".join(ACTION_ORDER))
    parser.add_argument("--instruction-embedder-path", metavar="DIR",
                        help="a local TF-Hub Universal Sentence Encoder large v5 folder: the policy then embeds "
                        "`task` strings with it (TensorFlow needed); without it, it takes the vectors only")
    args = parser.parse_args(argv)
    try:
        out = convert_checkpoint(args.source, args.output_dir, args.action_order, args.instruction_embedder_path)
    except (ValueError, KeyError, OSError) as e:
        parser.exit(2, f"{parser.prog}: error: {e}\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
