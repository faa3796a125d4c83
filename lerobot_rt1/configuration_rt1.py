"""Configuration of the RT-1 policy (``--policy.type=rt1``): RT-1's model and its training recipe."""

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.configs.types import FeatureType
from lerobot.optim.schedulers import LRSchedulerConfig
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_rt1.cpu_features import cpu_has_fast_bfloat16, say_amp_falls_back_to_float32
from lerobot_rt1.optim import RT1AdamConfig, RT1CosineDecayConfig

# The allowed values of the string fields (the modules that implement them check them too).
BINNING_RULES = ("uniform", "rt1_official")  # action_tokenizer.py
PADDING_MODES = ("tf_same", "symmetric")  # film_efficientnet.py
STRIDE_CONTROLS = ("every_tick", "hold")  # RT1Policy
FEED_FORWARD_TYPES = ("linear", "gelu", "swiglu")  # transformer.py
HISTORY_WARMUPS = ("repeat_first", "grow")  # history.py
DISCRETE_DECODINGS = ("classes", "rt1_official")  # action_tokenizer.py / RT1Policy
INSTRUCTION_EMBEDDERS = ("use_multilingual_v3", "tfhub")  # instruction_embedding.py
INITIALIZATIONS = ("rt1_official", "pytorch")  # initialization.py
FRAME_PREPROCESSINGS = ("resize", "resize_with_pad")  # frames.py / RT1ImageFormatStep
OPTIMIZER_SCHEDULES = ("constant", "cosine")  # optim.py

# ImageNet's channel statistics, the encoder's input normalisation for new policies.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def token_grid(image_size: tuple[int, int], padding: str) -> tuple[int, int]:
    """(h, w) of the output grid: EfficientNet halves the size five times (stem + 4 stride-2 stages),
    rounding down with ``tf_same`` padding and up with ``symmetric`` padding (300 -> 9 or 10)."""
    def shrink(size: int) -> int:
        for _ in range(5):
            size = size // 2 if padding == "tf_same" else -(-size // 2)
        return size

    return shrink(image_size[0]), shrink(image_size[1])


@PreTrainedConfig.register_subclass("rt1")
@dataclass
class RT1Config(PreTrainedConfig):
    """RT-1, Brohan et al. 2022 (arXiv:2212.06817). The defaults are the published model (35 M parameters):
    6 frames of history, 300x300 frames into a FiLM-EfficientNet-B3, 8 TokenLearner tokens per frame, an
    8-layer decoder-only transformer and 256 bins per action dimension.

    Inputs: one or more ``observation.image*`` cameras (any size, resized to ``image_size``), the instruction
    (the ``task`` string, embedded by the preprocessor with the Universal Sentence Encoder, or a precomputed
    512-d dataset feature named by ``instruction_key``), and optionally ``observation.state``. Output:
    ``action``, one token per dimension, turned back into values by the postprocessor.

    Inputs and outputs:
        n_obs_steps: frames of history (RT-1: 6): the training window and the closed-loop history.
        history_stride: dataset frames from one history frame to the next, in training windows and in the
            closed-loop history alike. 1 (default): consecutive frames, right for data recorded at RT-1's
            3 Hz (the fractal data). On a 30 fps robot recording, 10 spaces the 6 frames 1/3 s apart (2 s
            in all) as RT-1's 3 Hz control does.
        history_warmup: the closed loop's first ``n_obs_steps - 1`` steps. ``repeat_first`` (default): the
            episode's first frame fills the window, as LeRobot's dataset pads an episode's start in training.
            ``grow``: the window holds only the frames seen so far (the official network's start from its
            zero state, whose unwritten frame slots no token attends to).
        history_stride_control: what ``select_action`` does at the control ticks between spaced frames
            (one call per dataset frame, i.e. at the recording's fps). ``every_tick`` (default): encode each
            tick's frame once and act at every tick from the spaced window ending at it, exactly the windows
            training saw. ``hold``: run the model every ``history_stride``-th tick only and repeat its action
            in between (RT-1's own 3 Hz, a tenth of the compute; the history then holds only the frames
            it acted on).
        normalization_mapping: LeRobot normalization per feature type. Frames stay in [0, 1] (the encoder
            applies ImageNet statistics itself); actions go to [-1, 1] by MIN_MAX (or QUANTILES) before binning.
        instruction_key: a dataset feature holding a precomputed 512-d instruction embedding; None embeds
            the ``task`` string. With a key, a ``task`` string is embedded into it only by a ``tfhub`` embedder.
        instruction_embedder: what embeds ``task``: ``use_multilingual_v3`` (default: the packaged USE
            multilingual v3, offline) or ``tfhub`` (a local TF-Hub sentence encoder folder, e.g. the
            USE-large v5 that Google's RT-1 checkpoints were trained with; needs TensorFlow).
        instruction_embedder_path: the TF-Hub folder of the ``tfhub`` embedder.
        instruction: the instruction for observations that come without one (an env without language,
            such as PushT under ``lerobot-eval``: ``--policy.instruction="push the T"``). None: the training
            data's task when it had one; a policy trained on several tasks then refuses, saying how to give one.
        use_state: add one ``observation.state`` token per frame (RT-1 uses images only).
        action_feature_names: what each action dim is: LeRobot's own field (``make_policy`` fills it from the
            training data's ``action`` names; ``lerobot-rollout`` orders a robot's actions by it); a converted
            Google checkpoint's 11 spec entries. None: unnamed.
        dataset_fps / dataset_tasks: the training data's fps and task strings, recorded in the config when the
            policy is made for a dataset (None / empty for a policy made without one). The policy server checks
            a robot's fps against ``dataset_fps``; a single-task policy given no instruction takes its one task
            (see ``instruction``).

    Image tokenizer:
        vision_backbone: torchvision EfficientNet, ``efficientnet_b3`` as in RT-1 (b0..b7).
        pretrained_backbone_weights: torchvision weights enum name for a new policy, or None to start from
            scratch. ``from_pretrained`` never downloads them: the checkpoint holds every weight.
        image_size: (H, W) every frame is resized to (RT-1: 300x300, aspect not kept).
        frame_preprocessing: what the preprocessor does to a frame first: ``resize`` (nothing; the network
            resizes it to ``image_size``) or ``resize_with_pad`` (the official callers' preparation of a frame
            for Google's checkpoints: fit into ``frame_pad_size`` keeping the aspect ratio, zero bars, back to
            uint8; ``frames.py``). A converted Google checkpoint's default.
        frame_pad_size: (H, W) of ``resize_with_pad`` (Google's training frames: 256x320).
        image_mean / image_std: the encoder's input normalisation ``(x - mean) / std`` of [0, 1] frames
            (ImageNet's; a converted Google checkpoint carries its own, see ``lerobot_rt1.google.convert``).
        batch_norm_eps: the backbone's BatchNorm epsilon; None keeps torchvision's (1e-5 for B0-B4). Keras,
            and so Google's checkpoints: 1e-3.
        backbone_padding: ``tf_same`` (Keras' asymmetric stride-2 padding, RT-1's 9x9 grid at 300x300) or
            ``symmetric`` (torchvision's: 10x10 at 300x300).
        use_film: condition every MBConv block on the instruction (RT-1) or not (ablation).
        backbone_stochastic_depth: drop probability of the MBConv residual branches in training (0.2, the
            Keras EfficientNet's drop-connect rate).
        use_token_learner: pool each frame's grid to ``num_image_tokens`` tokens (RT-1) or keep the grid.
        num_image_tokens: TokenLearner tokens per frame and camera (RT-1: 8).
        token_learner_hidden_dim: width of TokenLearner's MLP (RT-1: 64).

    Transformer:
        dim_model: the transformer's width (RT-1: 512).
        image_token_dim: width of the image tokens (the encoder's 1x1 projection and TokenLearner), which the
            transformer's input Dense maps to ``dim_model``; None: ``dim_model``. (Google's rt1multirobot:
            512-d tokens, a 1024-wide transformer.)
        num_layers / num_heads / head_dim: depth, heads and per-head width (RT-1: 8 / 8 / 128).
        feed_forward: ``linear`` (RT-1's single Dense), ``gelu`` or ``swiglu``.
        dim_feedforward: hidden width of the ``gelu`` / ``swiglu`` feed-forward (unused by ``linear``).
        dropout: attention-weight and feed-forward dropout (RT-1: 0.1).
        initialization: how a new policy's layers start: ``rt1_official`` (Keras' defaults, as the official
            code: glorot-uniform kernels and zero biases, positions included; ``initialization.py``) or
            ``pytorch`` (PyTorch's module defaults: ``nn.Linear``'s, and N(0, 1) positions). The backbone
            keeps torchvision's (or ImageNet's) weights either way; a checkpoint overwrites them all.
        autoregressive: the paper's ablation (Table 13), action tokens decoded one dimension at a time from
            the earlier ones. False = RT-1: one pass, zeroed action-token inputs.

    Action tokenizer:
        num_bins: tokens per action dimension (RT-1: 256).
        action_binning: ``uniform`` (equal bins on [-1, 1], decoded at bin centres: the paper) or
            ``rt1_official`` (the official code's x255-and-truncate, decoded at the lower edge).
        discrete_action_dims: action dims holding a class index (RT-1's mode token, a binary gripper); they
            bypass normalization and take one token per class.
        discrete_action_classes: the number of classes of each ``discrete_action_dims`` entry.
        discrete_action_decoding: ``classes`` (default): a discrete dim's token is the argmax over its classes.
            ``rt1_official``: the argmax over all ``num_bins`` tokens, a token beyond the classes read as
            class 0 (the official detokenizer of ``terminate_episode``).
        action_token_order: which action dim each of the A action tokens predicts (a permutation of
            0..A-1); empty: token k predicts dim k. Google's checkpoints emit their tokens in the order of
            the gin macro ``ACTION_ORDER``, not in the order of the flattened action.

    Fine-tuning a checkpoint on data of another layout (``lerobot-train --policy.path=<checkpoint>`` on a
    dataset with other cameras, action size or action names, ``lerobot_rt1.fine_tune``):
        action_name_map: ``{dataset action name: checkpoint action name}``, the dataset dims whose action
            token slots keep their pretrained meaning (e.g. the fractal copy's ``x`` onto Google's
            ``world_vector.0``); a dim named as one of the checkpoint's maps onto it by itself; the other dims'
            slots start fresh.
        base_checkpoint / base_kept / base_fresh: written when a policy is made that way: the checkpoint its
            weights came from, what carried over and what was initialised fresh (the model card says it).

    Training preset:
        random_shift: augmentation, zero-pad then random-crop by this fraction of (H, W); RT-1 pads 20/256
            and 50/320 of its 256x320 frames. (0, 0) turns it off.
        optimizer_lr / optimizer_eps / optimizer_weight_decay / optimizer_grad_clip_norm: Adam (RT-1: lr 1e-4,
            eps 1e-7, no weight decay).
        optimizer_schedule: the learning rate over training: ``constant`` (RT-1's), or ``cosine``: a half cosine
            from ``optimizer_lr`` down to ``scheduler_final_lr_ratio`` times it over ``scheduler_decay_steps``
            (None: the rest of the run; fix it when a run is continued to more steps), after
            ``scheduler_warmup_steps`` of linear warm-up (which ``constant`` also takes). ``optim.py``.
        compile_model: ``torch.compile`` the image encoder, TokenLearner and transformer for training and
            ``select_action`` (parameter names, and so checkpoints, unchanged), with ``compile_backend``
            (``inductor``; ``aot_eager`` only traces).

    Precision: LeRobot's ``use_amp`` trains under bfloat16 autocast, the loss in float32. On a CPU without
    native bfloat16 (AVX-512 BF16 / AMX) it trains in float32 instead and says so once.
        amp_when_acting: whether ``select_action`` also runs under autocast when ``use_amp`` is set (and
            ``lerobot-eval`` wraps the rollout in it). None: on a GPU, not on a CPU, where batch-1 acting is
            faster in float32 (``docs/performance.md``).

    CPU speed (``cpu_speed.py``: the same numbers, computed faster on a CPU; None: on where measured to pay):
        cpu_depthwise_tap_grad: stride-1 depthwise weight gradients tap by tap where the kernel overhangs the
            map (frames below ~160 px; training).
        cpu_float32_depthwise: 5x5 and stride-2 depthwise convs in float32 under CPU bfloat16 autocast.
        cpu_fold_batchnorm: gradient-free evaluation through a BatchNorm-folded copy of the backbone (acting).
        cpu_onednn_linear: the transformer's float32 inference through oneDNN's inner product (acting; automatic
            on AMD and AVX2 CPUs for transformers at least 512 wide).
    """

    # Inputs and outputs.
    n_obs_steps: int = 6
    history_stride: int = 1
    history_stride_control: str = "every_tick"
    history_warmup: str = "repeat_first"
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MIN_MAX,
            "ACTION": NormalizationMode.MIN_MAX,
        }
    )
    instruction_key: str | None = None
    instruction_embedder: str = "use_multilingual_v3"
    instruction_embedder_path: str | None = None
    instruction: str | None = None
    use_state: bool = False
    action_feature_names: list[str] | None = None
    dataset_fps: float | None = None
    dataset_tasks: list[str] = field(default_factory=list)

    # Image tokenizer: FiLM-EfficientNet and TokenLearner.
    vision_backbone: str = "efficientnet_b3"
    pretrained_backbone_weights: str | None = "EfficientNet_B3_Weights.IMAGENET1K_V1"
    image_size: tuple[int, int] = (300, 300)
    frame_preprocessing: str = "resize"
    frame_pad_size: tuple[int, int] = (256, 320)
    image_mean: tuple[float, float, float] = IMAGENET_MEAN
    image_std: tuple[float, float, float] = IMAGENET_STD
    batch_norm_eps: float | None = None
    backbone_padding: str = "tf_same"
    use_film: bool = True
    backbone_stochastic_depth: float = 0.2
    use_token_learner: bool = True
    num_image_tokens: int = 8
    token_learner_hidden_dim: int = 64

    # Transformer.
    dim_model: int = 512
    image_token_dim: int | None = None
    num_layers: int = 8
    num_heads: int = 8
    head_dim: int = 128
    feed_forward: str = "linear"
    dim_feedforward: int = 512
    dropout: float = 0.1
    autoregressive: bool = False
    initialization: str = "rt1_official"

    # Action tokenizer.
    num_bins: int = 256
    action_binning: str = "uniform"
    discrete_action_dims: list[int] = field(default_factory=list)
    discrete_action_classes: list[int] = field(default_factory=list)
    discrete_action_decoding: str = "classes"
    action_token_order: list[int] = field(default_factory=list)

    # Fine-tuning onto another data layout.
    action_name_map: dict[str, str] = field(default_factory=dict)
    base_checkpoint: str | None = None
    base_kept: list[str] = field(default_factory=list)
    base_fresh: list[str] = field(default_factory=list)

    # Training preset.
    random_shift: tuple[float, float] = (20 / 256, 50 / 320)
    optimizer_lr: float = 1e-4
    optimizer_eps: float = 1e-7
    optimizer_weight_decay: float = 0.0
    optimizer_grad_clip_norm: float = 10.0
    optimizer_schedule: str = "constant"
    scheduler_warmup_steps: int = 0
    scheduler_decay_steps: int | None = None
    scheduler_final_lr_ratio: float = 0.0
    compile_model: bool = False
    compile_backend: str = "inductor"

    # Precision and CPU speed.
    amp_when_acting: bool | None = None
    cpu_depthwise_tap_grad: bool | None = None
    cpu_float32_depthwise: bool | None = None
    cpu_fold_batchnorm: bool | None = None
    cpu_onednn_linear: bool | None = None

    def __post_init__(self):
        super().__post_init__()
        if self.n_obs_steps < 1:
            raise ValueError(f"n_obs_steps must be >= 1, got {self.n_obs_steps}.")
        if self.history_stride < 1:
            raise ValueError(f"history_stride must be >= 1 (dataset frames between history frames), got "
                             f"{self.history_stride}.")
        if self.autoregressive and self.history_stride > 1 and self.history_stride_control == "every_tick":
            raise ValueError("The autoregressive ablation with history_stride > 1 needs "
                             "history_stride_control='hold' (its past actions are those of the spaced frames).")
        for name, value, allowed in (
            ("history_stride_control", self.history_stride_control, STRIDE_CONTROLS),
            ("backbone_padding", self.backbone_padding, PADDING_MODES),
            ("feed_forward", self.feed_forward, FEED_FORWARD_TYPES),
            ("action_binning", self.action_binning, BINNING_RULES),
            ("history_warmup", self.history_warmup, HISTORY_WARMUPS),
            ("discrete_action_decoding", self.discrete_action_decoding, DISCRETE_DECODINGS),
            ("instruction_embedder", self.instruction_embedder, INSTRUCTION_EMBEDDERS),
            ("initialization", self.initialization, INITIALIZATIONS),
            ("frame_preprocessing", self.frame_preprocessing, FRAME_PREPROCESSINGS),
            ("optimizer_schedule", self.optimizer_schedule, OPTIMIZER_SCHEDULES),
        ):
            if value not in allowed:
                raise ValueError(f"`{name}` must be one of {allowed}, got {value!r}.")
        decay = self.scheduler_decay_steps
        if self.scheduler_warmup_steps < 0 or (decay is not None and decay < 1):
            raise ValueError(f"`scheduler_warmup_steps` must be >= 0 and `scheduler_decay_steps` >= 1 or None, got "
                             f"{self.scheduler_warmup_steps} and {self.scheduler_decay_steps}.")
        if not 0.0 <= self.scheduler_final_lr_ratio <= 1.0:
            raise ValueError(f"`scheduler_final_lr_ratio` must lie in [0, 1], got {self.scheduler_final_lr_ratio}.")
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
        if self.autoregressive and self.history_warmup != "repeat_first":
            raise ValueError("The autoregressive ablation keeps a full window of past actions: it needs "
                             "history_warmup='repeat_first'.")
        for name in ("image_mean", "image_std"):
            values = tuple(getattr(self, name))
            if len(values) != 3 or (name == "image_std" and min(values) <= 0):
                raise ValueError(f"`{name}` must be 3 numbers (RGB){', all > 0' if name == 'image_std' else ''}, "
                                 f"got {values}.")
        if self.batch_norm_eps is not None and self.batch_norm_eps <= 0:
            raise ValueError(f"`batch_norm_eps` must be > 0 (or None: torchvision's), got {self.batch_norm_eps}.")

    @property
    def discrete_actions(self) -> dict[int, int]:
        """{action dim: number of classes} for the discrete action dimensions."""
        return dict(zip(self.discrete_action_dims, self.discrete_action_classes, strict=True))

    @property
    def action_dim(self) -> int:
        return self.action_feature.shape[0]

    @property
    def token_dim(self) -> int:
        """Width of the image tokens: ``image_token_dim``, else ``dim_model``."""
        return self.image_token_dim or self.dim_model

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
        )

    def get_scheduler_preset(self) -> LRSchedulerConfig | None:
        """None (a constant rate, as RT-1 trains) unless ``optimizer_schedule`` or a warm-up asks for one."""
        constant = self.optimizer_schedule == "constant"
        if constant and self.scheduler_warmup_steps == 0:
            return None
        return RT1CosineDecayConfig(num_warmup_steps=self.scheduler_warmup_steps,
                                    num_decay_steps=None if constant else self.scheduler_decay_steps,
                                    final_lr_ratio=1.0 if constant else self.scheduler_final_lr_ratio)  # 1.0: held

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
        names = self.action_feature_names
        if names and len(names) != self.action_dim:
            raise ValueError(f"`action_feature_names` names {len(names)} dims; `{ACTION}` has {self.action_dim}.")
        if self.action_token_order and sorted(self.action_token_order) != list(range(self.action_dim)):
            raise ValueError(f"`action_token_order` must be a permutation of the {self.action_dim} action dims "
                             f"0..{self.action_dim - 1}, got {self.action_token_order}.")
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
    def amp_in_effect(self) -> bool:
        """``use_amp``, unless the device has no fast bfloat16 (a CPU without AVX-512 BF16 / AMX), where
        float32 is the faster choice (said once)."""
        if not self.use_amp:
            return False
        if torch.device(self.device or "cpu").type == "cpu" and not cpu_has_fast_bfloat16():
            say_amp_falls_back_to_float32()
            return False
        return True

    @property
    def amp_acting(self) -> bool:
        """Whether ``select_action`` runs under autocast: ``amp_in_effect`` and ``amp_when_acting`` (None: on a
        GPU only)."""
        if not self.amp_in_effect:
            return False
        if self.amp_when_acting is not None:
            return self.amp_when_acting
        return torch.device(self.device or "cpu").type != "cpu"

    @property
    def dtype(self) -> str:
        """Autocast dtype for ``lerobot-train`` (LeRobot sets Accelerate's mixed precision from it): bfloat16
        when ``amp_in_effect`` (float16 on a GPU without bfloat16), else float32. Not a field."""
        if not self.amp_in_effect:
            return "float32"
        if str(self.device).startswith("cuda") and torch.cuda.is_available() and not torch.cuda.is_bf16_supported():
            return "float16"
        return "bfloat16"

    @property
    def observation_delta_indices(self) -> list[int]:
        """The window's frames relative to the current one: ``-(T-1)*stride, ..., -stride, 0``."""
        return list(range((1 - self.n_obs_steps) * self.history_stride, 1, self.history_stride))

    @property
    def action_delta_indices(self) -> list[int]:
        """The actions of the window's frames (RT-1 trains on every frame's action)."""
        return self.observation_delta_indices

    @property
    def reward_delta_indices(self) -> None:
        return None

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path: str | Path, **kwargs: Any) -> "RT1Config":
        """LeRobot's ``PreTrainedConfig.from_pretrained`` (same arguments, ``cli_overrides`` included); a
        checkpoint folder saved by lerobot_policy_rt1 0.1 loads as today's (``legacy.upgrade_saved_fields``)."""
        from lerobot_rt1.legacy import upgraded_config_folder

        with upgraded_config_folder(pretrained_name_or_path) as folder:
            config = PreTrainedConfig.from_pretrained(folder, **kwargs)
        if not isinstance(config, RT1Config):
            raise ValueError(f"{pretrained_name_or_path} holds a `{config.type}` policy, not RT-1.")
        return config
