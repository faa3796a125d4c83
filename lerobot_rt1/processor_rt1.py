"""RT-1's processor pipelines: what happens to a batch before and after the model.

Pre:  rename -> the checkpoint's cameras and state size -> add batch dim -> device -> keep the discrete
      actions' classes -> normalize (actions to [-1, 1]; the state, never the instruction) -> frames to float
      (B, [T,] 3, H, W) in [0, 1] -> embed the instruction (USE of ``task``) -> bin the actions (writes
      ``action.tokens``).
Post: un-bin (tokens -> normalized float actions) -> unnormalize -> the discrete actions' classes back -> CPU.

What is normalized is carried in the saved steps, not in the statistics: LeRobot's normalizer lists the
observation keys it may touch (``normalize_observation_keys``: never the instruction vector), and the
discrete action dims bypass it (``rt1_action_classes``), so statistics or features that ``lerobot-train``
passes over the saved ones (a fine-tune, a resume) cannot scale a class index or an instruction.
"""

from dataclasses import dataclass, field
from typing import Any

import torch
from lerobot.configs.types import FeatureType, PipelineFeatureType, PolicyFeature
from lerobot.processor import (
    ObservationProcessorStep,
    PolicyAction,
    PolicyActionProcessorStep,
    PolicyProcessorPipeline,
    ProcessorStep,
    ProcessorStepRegistry,
)
from lerobot.processor.factory import make_default_policy_processor_steps, make_policy_processor_pipelines
from lerobot.processor.pipeline import EnvTransition, TransitionKey
from lerobot.utils.constants import ACTION, ACTION_TOKENS, OBS_IMAGE, OBS_STATE

from lerobot_rt1.action_tokenizer import ActionTokenizer
from lerobot_rt1.configuration_rt1 import RT1Config
from lerobot_rt1.frames import resize_with_pad
from lerobot_rt1.instruction_embedding import EMBEDDING_DIM, shared_embedder
from lerobot_rt1.modeling_rt1 import OBS_INSTRUCTION, OBS_NO_INSTRUCTION

NUM_CLIPPED = "action.num_clipped"
ACTION_CLASSES = "action.classes"
"""Complementary-data key of the discrete action dims' class indices (..., n_discrete), held beside the
normalizer: written before it (preprocessor) or by the detokenizer (postprocessor)."""


def _batch_size(observation: dict[str, Any]) -> int | None:
    for value in observation.values():
        if isinstance(value, torch.Tensor) and value.dim() > 0:
            return value.shape[0]
    return None


def _device(observation: dict[str, Any]) -> torch.device:
    for value in observation.values():
        if isinstance(value, torch.Tensor):
            return value.device
    return torch.device("cpu")


@ProcessorStepRegistry.register(name="rt1_instruction_embedding")
@dataclass
class RT1InstructionEmbeddingStep(ObservationProcessorStep):
    """Embeds the ``task`` strings with the Universal Sentence Encoder into ``output_key`` (B, 512):
    ``observation.language.embedding``, or a policy's ``instruction_key`` when it takes precomputed vectors
    and a ``tfhub`` embedder may fill them in (observations that carry the vectors keep them).

    ``embedder``: ``use_multilingual_v3`` (packaged) or ``tfhub`` with ``embedder_path`` (a local TF-Hub
    folder: USE-large v5 for Google's checkpoints; override it at load time with
    ``preprocessor_overrides={"rt1_instruction_embedding": {"embedder_path": ...}}``).

    Observations without a ``task`` (an env without language, as PushT; ``lerobot-rollout`` without
    ``--task``) are marked in ``observation.language.missing`` (B,) and get the policy's default instruction
    there (``RT1Config.instruction``, or the one training task). ``trained_tasks`` is read from the files of
    earlier versions and unused (the policy's config holds the tasks).
    """

    task_key: str = "task"
    trained_tasks: list[str] = field(default_factory=list)
    embedder: str = "use_multilingual_v3"
    embedder_path: str | None = None
    output_key: str = OBS_INSTRUCTION

    def _texts(self, task: Any, batch_size: int | None) -> list[str]:
        if task is None:
            texts = [""] * (batch_size or 1)
        elif isinstance(task, str):
            texts = [task] * (batch_size or 1)
        elif isinstance(task, (list, tuple)) and all(isinstance(t, str) for t in task):
            texts = list(task)
        else:
            raise TypeError(
                f"`{self.task_key}` must be a str or a list of str (one per batch item), got "
                f"{type(task).__name__}: {task!r}"
            )
        if batch_size is not None and len(texts) != batch_size:
            raise ValueError(f"`{self.task_key}` has {len(texts)} strings for a batch of {batch_size}.")
        return texts

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        if self.output_key != OBS_INSTRUCTION and self.output_key in observation:
            return observation  # precomputed vectors (``instruction_key``)
        complementary = self.transition.get(TransitionKey.COMPLEMENTARY_DATA) or {}
        texts = self._texts(complementary.get(self.task_key), _batch_size(observation))
        device = _device(observation)
        if self.embedder == "tfhub" and self.embedder_path is None:
            raise ValueError(
                f"This RT-1 takes {EMBEDDING_DIM}-d instruction vectors `{self.output_key}` from a TF-Hub sentence "
                "encoder (Google's checkpoints: Universal Sentence Encoder large v5); the observation has none and "
                "no encoder folder is set. Give the vectors, or the folder: `python -m lerobot_rt1.google.convert ... "
                "--instruction-embedder-path DIR`, or preprocessor_overrides={'rt1_instruction_embedding': "
                "{'embedder_path': DIR}}.")
        observation[self.output_key] = shared_embedder(self.embedder, self.embedder_path)(texts).to(device)
        if not all(texts):
            observation[OBS_NO_INSTRUCTION] = torch.tensor([not text for text in texts], device=device)
        return observation

    def get_config(self) -> dict[str, Any]:
        return {"task_key": self.task_key, "embedder": self.embedder, "embedder_path": self.embedder_path,
                "output_key": self.output_key}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        features[PipelineFeatureType.OBSERVATION][self.output_key] = PolicyFeature(
            type=FeatureType.LANGUAGE, shape=(EMBEDDING_DIM,)
        )
        return features


@ProcessorStepRegistry.register(name="rt1_observation_check")
@dataclass
class RT1ObservationCheckStep(ObservationProcessorStep):
    """Before normalization: the observation has the checkpoint's cameras and state size, or an error names
    what the policy was trained with and what it was given (a robot with other cameras or joints)."""

    cameras: list[str] = field(default_factory=list)
    state_dim: int | None = None

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        given = sorted(k for k in observation if k.startswith("observation.images"))
        missing = [cam for cam in self.cameras if cam not in observation]
        if missing:
            raise KeyError(
                f"The policy was trained with cameras {self.cameras}; the observation has {given} (missing "
                f"{missing}). Name the robot's cameras as in training, or map them with --rename_map."
            )
        state = observation.get(OBS_STATE)
        if self.state_dim is not None and isinstance(state, torch.Tensor) and state.shape[-1] != self.state_dim:
            raise ValueError(
                f"`{OBS_STATE}` has {state.shape[-1]} values; the policy was trained with {self.state_dim} "
                "(a robot with other joints than the training data's)."
            )
        return observation

    def get_config(self) -> dict[str, Any]:
        return {"cameras": list(self.cameras), "state_dim": self.state_dim}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features


@ProcessorStepRegistry.register(name="rt1_image_format")
@dataclass
class RT1ImageFormatStep(ObservationProcessorStep):
    """Camera frames as the model takes them: float in [0, 1], channels first. uint8 frames are scaled by
    1/255 and channel-last ones (..., H, W, 3) are permuted; a frame that is not RGB is an error naming it.
    ``cameras``: the policy's (empty, for a pipeline made before the policy's features were known: every
    ``observation.image*`` key). ``pad_size`` (H, W): first fit each frame of another size into it as the
    official RT-1 callers do (``frames.resize_with_pad``, then uint8; ``frame_preprocessing``)."""

    cameras: list[str] = field(default_factory=list)
    pad_size: list[int] | None = None

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        cameras = self.cameras or [key for key in observation if key.startswith(OBS_IMAGE)]
        for key in cameras:
            image = observation.get(key)
            if not isinstance(image, torch.Tensor):
                continue  # a missing camera: RT1ObservationCheckStep has named it
            if image.shape[-3] != 3 and image.shape[-1] == 3:
                image = image.movedim(-1, -3)
            if image.dim() < 3 or image.shape[-3] != 3:
                raise ValueError(f"Camera `{key}` must have 3 (RGB) channels, got shape {tuple(image.shape)}.")
            if image.dtype != torch.uint8 and not image.is_floating_point():
                raise TypeError(f"Camera `{key}` must be float in [0, 1] or uint8, got {image.dtype}.")
            if self.pad_size is not None and tuple(image.shape[-2:]) != tuple(self.pad_size):
                if image.is_floating_point():  # LeRobot's k / 255 frames back to their uint8 values
                    image = (image * 255).round().clamp(0, 255).to(torch.uint8)
                image = resize_with_pad(image, *self.pad_size)
            if image.dtype == torch.uint8:
                image = image.float() / 255.0
            observation[key] = image
        return observation

    def get_config(self) -> dict[str, Any]:
        config = {"cameras": list(self.cameras)}
        if self.pad_size is not None:
            config["pad_size"] = list(self.pad_size)
        return config

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features


def tokenizer_fields(config: RT1Config) -> dict[str, Any]:
    """The action tokenizer and detokenizer steps' fields for ``config`` (``action_dim`` None while the
    config's features are not known yet: the first action's size then)."""
    return {
        "action_dim": config.action_dim if config.action_feature is not None else None,
        "num_bins": config.num_bins,
        "discrete_action_dims": list(config.discrete_action_dims),
        "discrete_action_classes": list(config.discrete_action_classes),
        "binning": config.action_binning,
        "discrete_decoding": config.discrete_action_decoding,
    }


@dataclass
class _TokenizerConfig:
    """Fields shared by the tokenizer and detokenizer steps (their saved JSON config)."""

    action_dim: int | None = None
    num_bins: int = 256
    discrete_action_dims: list[int] = field(default_factory=list)
    discrete_action_classes: list[int] = field(default_factory=list)
    binning: str = "uniform"
    discrete_decoding: str = "classes"

    def __post_init__(self):
        self._tokenizers: dict[int, ActionTokenizer] = {}
        if self.action_dim is not None:
            self._tokenizer(self.action_dim)

    def _tokenizer(self, action_dim: int) -> ActionTokenizer:
        """The tokenizer of ``action_dim``-d actions (``self.action_dim``, when set, is the only size taken)."""
        action_dim = self.action_dim if self.action_dim is not None else action_dim
        if action_dim not in self._tokenizers:
            self._tokenizers[action_dim] = ActionTokenizer(
                action_dim, self.num_bins, dict(zip(self.discrete_action_dims, self.discrete_action_classes,
                                                    strict=True)), self.binning, self.discrete_decoding)
        return self._tokenizers[action_dim]

    def get_config(self) -> dict[str, Any]:
        return {
            "action_dim": self.action_dim,
            "num_bins": self.num_bins,
            "discrete_action_dims": list(self.discrete_action_dims),
            "discrete_action_classes": list(self.discrete_action_classes),
            "binning": self.binning,
            "discrete_decoding": self.discrete_decoding,
        }

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features


@ProcessorStepRegistry.register(name="rt1_action_tokenizer")
@dataclass
class RT1ActionTokenizerStep(_TokenizerConfig, ProcessorStep):
    """Normalized ``action`` (..., A) -> ``action.tokens`` (..., A) int64; a no-op without an action
    (inference). Also writes ``action.num_clipped``: continuous values outside [-1, 1], clipped into
    the end bins."""

    def __call__(self, transition: EnvTransition) -> EnvTransition:
        action = transition.get(TransitionKey.ACTION)
        if action is None:
            return transition
        if not isinstance(action, torch.Tensor):
            raise TypeError(f"`{ACTION}` must be a tensor, got {type(action).__name__}.")
        complementary = dict(transition.get(TransitionKey.COMPLEMENTARY_DATA) or {})
        if not bool(torch.isfinite(action).all()):
            raise ValueError(f"Non-finite values (NaN/inf) in `{ACTION}` {_locate_bad_rows(action, complementary)}.")
        if self.discrete_action_dims:
            classes = complementary.get(ACTION_CLASSES)
            if classes is None:
                raise ValueError(
                    f"`{ACTION}` has discrete dims {self.discrete_action_dims} but this preprocessor kept no class "
                    f"indices (`{ACTION_CLASSES}`): it lacks the `rt1_action_classes` step before "
                    "`normalizer_processor` (saved by lerobot_policy_rt1 0.2 or earlier), so the classes would be "
                    "normalized. Upgrade the checkpoint once: `python -m lerobot_rt1.legacy <pretrained_model>`.")
            action = action.clone()
            action[..., self.discrete_action_dims] = classes.to(action)
        tokenizer = self._tokenizer(action.shape[-1])
        complementary[ACTION_TOKENS] = tokenizer.tokenize(action)
        complementary[NUM_CLIPPED] = tokenizer.count_out_of_range(action)
        new_transition = dict(transition)
        new_transition[TransitionKey.COMPLEMENTARY_DATA] = complementary
        return new_transition


def _locate_bad_rows(action: torch.Tensor, complementary: dict[str, Any]) -> str:
    """Where the non-finite actions are, by dataset episode and frame index if the batch has them."""
    bad = ~torch.isfinite(action.reshape(action.shape[0], -1)).all(dim=1) if action.dim() > 1 else None
    if bad is None:
        return "(unbatched)"
    rows = bad.nonzero().flatten().tolist()
    where = []
    for row in rows[:5]:
        parts = [f"batch item {row}"]
        for key in ("episode_index", "index", "frame_index"):
            value = complementary.get(key)
            if isinstance(value, torch.Tensor) and value.dim() > 0 and value.shape[0] == action.shape[0]:
                parts.append(f"{key}={int(value[row])}")
        where.append(" ".join(parts))
    return "at " + "; ".join(where) + (" ..." if len(rows) > 5 else "")


@ProcessorStepRegistry.register(name="rt1_action_detokenizer")
@dataclass
class RT1ActionDetokenizerStep(_TokenizerConfig, PolicyActionProcessorStep):
    """Action tokens (..., A) -> float32 normalized actions (bin values; class index for discrete dims)."""

    def action(self, action: PolicyAction) -> PolicyAction:
        if action.is_floating_point():
            raise TypeError(
                f"RT-1's postprocessor expects integer action tokens from the policy, got {action.dtype}."
            )
        return self._tokenizer(action.shape[-1]).detokenize(action)

    def __call__(self, transition: EnvTransition) -> EnvTransition:
        """Also hands the discrete dims' classes past the unnormalizer (``action.classes``)."""
        transition = super().__call__(transition)
        if self.discrete_action_dims:
            complementary = dict(transition.get(TransitionKey.COMPLEMENTARY_DATA) or {})
            complementary[ACTION_CLASSES] = transition[TransitionKey.ACTION][..., self.discrete_action_dims].clone()
            transition[TransitionKey.COMPLEMENTARY_DATA] = complementary
        return transition


@ProcessorStepRegistry.register(name="rt1_action_classes")
@dataclass
class RT1ActionClassesStep(ProcessorStep):
    """Keeps the discrete action dims (class indices) out of LeRobot's normalizer, whatever statistics it
    holds. In the preprocessor (``restore=False``, before ``normalizer_processor``) it copies
    ``action[..., discrete_action_dims]`` to ``action.classes``, which the tokenizer bins; in the
    postprocessor (``restore=True``, after ``unnormalizer_processor``) it writes the detokenizer's classes
    back into those dims. A no-op without an action or without discrete dims."""

    discrete_action_dims: list[int] = field(default_factory=list)
    restore: bool = False

    def __call__(self, transition: EnvTransition) -> EnvTransition:
        action = transition.get(TransitionKey.ACTION)
        if not self.discrete_action_dims or not isinstance(action, torch.Tensor):
            return transition
        transition = dict(transition)
        complementary = dict(transition.get(TransitionKey.COMPLEMENTARY_DATA) or {})
        if not self.restore:
            if action.shape[-1] <= max(self.discrete_action_dims):
                raise ValueError(f"`{ACTION}` has {action.shape[-1]} dims; the policy's discrete dims are "
                                 f"{self.discrete_action_dims}.")
            complementary[ACTION_CLASSES] = action[..., self.discrete_action_dims].clone()
            transition[TransitionKey.COMPLEMENTARY_DATA] = complementary
        elif ACTION_CLASSES in complementary:
            action = action.clone()
            action[..., self.discrete_action_dims] = complementary[ACTION_CLASSES].to(action)
            transition[TransitionKey.ACTION] = action
        return transition

    def get_config(self) -> dict[str, Any]:
        return {"discrete_action_dims": list(self.discrete_action_dims), "restore": self.restore}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features


def normalized_observation_keys(config: RT1Config) -> set[str]:
    """The observation keys LeRobot's normalizer may touch: every input feature but a precomputed instruction
    vector (``instruction_key``); before the features are known, the state only (frames are not
    normalized by default and no other observation reaches the model)."""
    keys = set(config.input_features or {}) or {OBS_STATE}
    return keys - {config.instruction_key}


def make_rt1_pre_post_processors(
    config: RT1Config,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """The RT-1 preprocessor (``policy_preprocessor``) and postprocessor (``policy_postprocessor``).

    ``config`` without features yet (LeRobot builds processors before ``make_policy`` fills them) gives
    pipelines that check no cameras or state size, format every ``observation.image*`` frame and tokenize
    actions of the size they come with."""
    default = make_default_policy_processor_steps(config, dataset_stats)
    default.normalize.normalize_observation_keys = normalized_observation_keys(config)
    state = config.robot_state_feature
    input_steps: list[ProcessorStep] = [
        default.rename_observations,
        RT1ObservationCheckStep(cameras=list(config.image_features), state_dim=state.shape[0] if state else None),
        default.add_batch_dim,
        default.to_device,
        RT1ActionClassesStep(list(config.discrete_action_dims)),
        default.normalize,
        RT1ImageFormatStep(cameras=list(config.image_features), pad_size=list(config.frame_pad_size)
                           if config.frame_preprocessing == "resize_with_pad" else None),
    ]
    embedder = {"embedder": config.instruction_embedder, "embedder_path": config.instruction_embedder_path}
    if config.instruction_key is None:
        input_steps.append(RT1InstructionEmbeddingStep(**embedder))
    elif config.instruction_embedder == "tfhub":
        input_steps.append(RT1InstructionEmbeddingStep(**embedder, output_key=config.instruction_key))
    tokenizer = tokenizer_fields(config)
    input_steps.append(RT1ActionTokenizerStep(**tokenizer))
    output_steps: list[ProcessorStep] = [RT1ActionDetokenizerStep(**tokenizer), default.unnormalize,
                                         RT1ActionClassesStep(list(config.discrete_action_dims), restore=True),
                                         default.to_cpu]
    return make_policy_processor_pipelines(input_steps, output_steps)


__all__ = [
    "RT1ActionClassesStep",
    "RT1ActionDetokenizerStep",
    "RT1ObservationCheckStep",
    "RT1ActionTokenizerStep",
    "RT1ImageFormatStep",
    "RT1InstructionEmbeddingStep",
    "make_rt1_pre_post_processors",
]
