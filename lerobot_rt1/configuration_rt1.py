"""Configuration of the RT-1 policy (``--policy.type=rt1``)."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.configs.types import FeatureType
from lerobot.optim import AdamConfig, OptimizerConfig
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_rt1.action_tokenizer import BINNING_RULES
from lerobot_rt1.film_efficientnet import PADDING_MODES, token_grid
from lerobot_rt1.transformer import FEED_FORWARD_TYPES


@OptimizerConfig.register_subclass("rt1_adam")
@dataclass
class RT1AdamConfig(AdamConfig):
    """LeRobot's ``adam`` optimizer config plus torch's ``fused`` switch: True runs Adam as one fused
    kernel over all parameters (CPU and CUDA); None lets torch choose (a loop over the parameters on a
    CPU, ``foreach`` on CUDA). Same update either way, up to rounding. RT-1's preset sets it from
    ``RT1Config.optimizer_fused``."""

    fused: bool | None = None


@PreTrainedConfig.register_subclass("rt1")
@dataclass
class RT1Config(PreTrainedConfig):
    """RT-1, Brohan et al. 2022 (arXiv:2212.06817). Defaults reproduce the published model (35 M
    parameters): 6 frames of history, 300x300 images into a FiLM-EfficientNet-B3, 8 TokenLearner
    tokens per image, an 8-layer decoder-only transformer and 256 bins per action dimension.

    Inputs: one or more ``observation.image*`` cameras (any size; resized to ``image_size``),
    the instruction (``task`` string, embedded with the Universal Sentence Encoder by the
    preprocessor, or a precomputed 512-d dataset feature named by ``instruction_key``), and
    optionally ``observation.state``. Output: ``action``, one token per dimension.

    Args:
        n_obs_steps: history length in frames (RT-1: 6). Training windows and inference history.
        normalization_mapping: LeRobot normalization per feature type. Images stay in [0, 1]
            (ImageNet statistics are applied inside the encoder); actions go to [-1, 1] by MIN_MAX
            (or QUANTILES) before binning.
        vision_backbone: torchvision EfficientNet (``efficientnet_b3`` as in RT-1; b0..b2 for CPU work).
        pretrained_backbone_weights: torchvision weights enum name, or None to start from scratch.
            Never downloaded when a checkpoint is loaded with ``from_pretrained``.
        image_size: (H, W) every frame is resized to before the backbone (RT-1: 300x300, no aspect kept).
        backbone_padding: ``tf_same`` (Keras' asymmetric stride-2 padding: 9x9 = 81 tokens at 300x300, as
            RT-1) or ``symmetric`` (torchvision's: 10x10 at 300x300, 9x9 at 288x288).
        use_film: condition every MBConv block on the instruction (RT-1) or not (ablation).
        backbone_stochastic_depth: drop probability of the MBConv residual branches in training (0.2,
            as the Keras EfficientNet's drop-connect rate).
        random_shift: training augmentation, zero-pad then random-crop by this fraction of (H, W);
            RT-1 pads 20/256 and 50/320 px of its 256x320 frames. (0, 0) disables it.
        use_token_learner: pool each image's grid to ``num_image_tokens`` (RT-1) or feed the whole grid.
        num_image_tokens: TokenLearner output tokens per image and camera (RT-1: 8).
        token_learner_hidden_dim: width of TokenLearner's MLP (RT-1: 64).
        dim_model: token and transformer width (RT-1: 512).
        num_layers / num_heads / head_dim: transformer depth, heads and per-head width (8 / 8 / 128).
        feed_forward: ``linear`` (RT-1's single Dense without activation), ``gelu`` or ``swiglu``.
        dim_feedforward: hidden width of the ``gelu``/``swiglu`` feed-forward (unused by ``linear``).
        dropout: transformer dropout (attention weights and feed-forward output).
        num_bins: tokens per action dimension (RT-1: 256).
        action_binning: ``uniform`` (256 equal bins on [-1, 1], bin-centre decoding, the paper's
            description) or ``rt1_official`` (the official code's x255-and-truncate, lower-edge decoding).
        discrete_action_dims: indices of action dims that hold a class index (e.g. RT-1's mode token,
            a binary gripper). They bypass normalization and use one token per class.
        discrete_action_classes: number of classes of each entry of ``discrete_action_dims``.
        autoregressive: the paper's ablation (Table 13): action tokens are embedded, attended to
            causally and decoded one dimension at a time. Default False = RT-1 (one pass, zeroed
            action-token inputs).
        use_state: add one ``observation.state`` token per frame (RT-1 uses images only).
        instruction_key: dataset feature holding a precomputed 512-d instruction embedding; None
            embeds the ``task`` string with the Universal Sentence Encoder.
        optimizer_lr / optimizer_eps / optimizer_weight_decay / optimizer_grad_clip_norm: Adam preset
            (RT-1: lr 1e-4, eps 1e-7, no weight decay).
        optimizer_fused: the preset's Adam runs fused (``RT1AdamConfig``, type ``rt1_adam``): one kernel
            for all parameters instead of a loop over them, the same update up to rounding. False: torch's
            default implementation.
        use_compile: ``torch.compile`` the image encoder, TokenLearner and transformer, for training and
            ``select_action``. Off by default: on a CPU the first process on a machine compiles for
            minutes (a 2-core Xeon: 443 s, then a 1.16x faster step; an AMX CPU and a 2-core AMD EPYC:
            139-262 s, then no faster), later ones ~30 s, reading inductor's on-disk cache
            (``python -m lerobot_rt1.benchmark --compile`` measures all three).
        compile_backend: the ``torch.compile`` backend (``inductor``; ``aot_eager`` and ``eager`` only
            trace: quick, for tests).
        cpu_keep_freed_memory: on a CPU, keep freed memory in the process instead of handing it back to
            the kernel after every step (two glibc ``mallopt`` settings, process-wide, applied when the
            policy is built; ``cpu_memory.py``). A training step then stops paying page faults for
            fresh pages: 1.25x faster in fp32 at ``configs/metaworld_cpu.json``'s shapes. The process keeps its
            peak memory resident. No effect on CUDA or without glibc.
        cpu_depthwise_tap_grad: on a CPU, a training step computes the weight gradient of a depthwise
            conv whose 5x5 kernel is larger than its feature map (EfficientNet's 5x5 stage on 3x3 maps,
            from frames below 160 px) as k*k multiply-sums over the batch instead of with
            oneDNN's kernel, which is ~10x slower for that case; the same gradient up to float rounding.
            No effect on CUDA, at inference, or where no kernel overhangs its map (RT-1's 300x300).

    Mixed precision: LeRobot's ``use_amp`` switch trains under bfloat16 autocast, on a CPU and on CUDA
    (``dtype`` below tells LeRobot which); the loss is computed in float32.
    """

    n_obs_steps: int = 6

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MIN_MAX,
            "ACTION": NormalizationMode.MIN_MAX,
        }
    )

    vision_backbone: str = "efficientnet_b3"
    pretrained_backbone_weights: str | None = "EfficientNet_B3_Weights.IMAGENET1K_V1"
    image_size: tuple[int, int] = (300, 300)
    backbone_padding: str = "tf_same"
    use_film: bool = True
    backbone_stochastic_depth: float = 0.2
    random_shift: tuple[float, float] = (20 / 256, 50 / 320)

    use_token_learner: bool = True
    num_image_tokens: int = 8
    token_learner_hidden_dim: int = 64

    dim_model: int = 512
    num_layers: int = 8
    num_heads: int = 8
    head_dim: int = 128
    feed_forward: str = "linear"
    dim_feedforward: int = 512
    dropout: float = 0.1

    num_bins: int = 256
    action_binning: str = "uniform"
    discrete_action_dims: list[int] = field(default_factory=list)
    discrete_action_classes: list[int] = field(default_factory=list)
    autoregressive: bool = False

    use_state: bool = False
    instruction_key: str | None = None

    optimizer_lr: float = 1e-4
    optimizer_eps: float = 1e-7
    optimizer_weight_decay: float = 0.0
    optimizer_grad_clip_norm: float = 10.0
    optimizer_fused: bool = True

    use_compile: bool = False
    compile_backend: str = "inductor"
    cpu_keep_freed_memory: bool = True
    cpu_depthwise_tap_grad: bool = True

    def __post_init__(self):
        super().__post_init__()
        if self.n_obs_steps < 1:
            raise ValueError(f"n_obs_steps must be >= 1, got {self.n_obs_steps}.")
        for name, value, allowed in (
            ("backbone_padding", self.backbone_padding, PADDING_MODES),
            ("feed_forward", self.feed_forward, FEED_FORWARD_TYPES),
            ("action_binning", self.action_binning, BINNING_RULES),
        ):
            if value not in allowed:
                raise ValueError(f"`{name}` must be one of {allowed}, got {value!r}.")
        if not self.vision_backbone.startswith("efficientnet_b"):
            raise ValueError(
                f"`vision_backbone` must be a torchvision EfficientNet (efficientnet_b0..b7), "
                f"got {self.vision_backbone!r}."
            )
        if len(self.discrete_action_dims) != len(self.discrete_action_classes):
            raise ValueError(
                "`discrete_action_dims` and `discrete_action_classes` must have the same length, got "
                f"{self.discrete_action_dims} and {self.discrete_action_classes}."
            )
        if len(set(self.discrete_action_dims)) != len(self.discrete_action_dims):
            raise ValueError(f"`discrete_action_dims` has duplicates: {self.discrete_action_dims}.")

    @property
    def discrete_actions(self) -> dict[int, int]:
        """{action dim: number of classes} for the discrete action dimensions."""
        return dict(zip(self.discrete_action_dims, self.discrete_action_classes, strict=True))

    @property
    def action_dim(self) -> int:
        return self.action_feature.shape[0]

    @property
    def tokens_per_image(self) -> int:
        if self.use_token_learner:
            return self.num_image_tokens
        h, w = token_grid(self.image_size, self.backbone_padding)
        return h * w

    @property
    def tokens_per_frame(self) -> int:
        """Image tokens of all cameras, plus one state token if ``use_state``."""
        return len(self.image_features) * self.tokens_per_image + int(self.use_state)

    def get_optimizer_preset(self) -> RT1AdamConfig:
        return RT1AdamConfig(
            lr=self.optimizer_lr,
            eps=self.optimizer_eps,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
            fused=True if self.optimizer_fused else None,
        )

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        if not self.image_features:
            raise ValueError(
                "RT-1 needs at least one camera: no `observation.image*` VISUAL feature among the input "
                f"features {sorted(self.input_features or {})}."
            )
        if self.action_feature is None:
            raise ValueError(
                f"RT-1 needs an `{ACTION}` output feature; got output features {sorted(self.output_features or {})}."
            )
        if len(self.action_feature.shape) != 1:
            raise ValueError(f"`{ACTION}` must be a vector, got shape {self.action_feature.shape}.")
        for dim in self.discrete_action_dims:
            if not 0 <= dim < self.action_dim:
                raise ValueError(
                    f"`discrete_action_dims` entry {dim} is outside the {self.action_dim}-d action."
                )
        if self.use_state and self.robot_state_feature is None:
            raise ValueError(
                f"`use_state=True` needs an `{OBS_STATE}` input feature; inputs are {sorted(self.input_features)}."
            )
        if self.instruction_key is not None:
            feature = (self.input_features or {}).get(self.instruction_key)
            if feature is None:
                raise ValueError(
                    f"`instruction_key` {self.instruction_key!r} is not an input feature; inputs are "
                    f"{sorted(self.input_features or {})}."
                )
            if feature.shape[-1] != 512:
                raise ValueError(
                    f"`instruction_key` {self.instruction_key!r} must be a 512-d embedding, got shape "
                    f"{feature.shape}."
                )
        for key, feature in self.image_features.items():
            if feature.type is not FeatureType.VISUAL or len(feature.shape) != 3 or feature.shape[0] != 3:
                raise ValueError(f"Camera `{key}` must be an RGB (3, H, W) image, got shape {feature.shape}.")

    @property
    def dtype(self) -> str:
        """Autocast dtype for ``lerobot-train`` (LeRobot reads ``dtype`` to set Accelerate's mixed
        precision): bfloat16 with ``use_amp`` (float16 only on a GPU without bfloat16), else float32.
        Not a field: ``use_amp`` stays the one switch."""
        if not self.use_amp:
            return "float32"
        if str(self.device).startswith("cuda") and torch.cuda.is_available() and not torch.cuda.is_bf16_supported():
            return "float16"
        return "bfloat16"

    @property
    def observation_delta_indices(self) -> list[int]:
        return list(range(1 - self.n_obs_steps, 1))

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(1 - self.n_obs_steps, 1))

    @property
    def reward_delta_indices(self) -> None:
        return None
