"""RT-1: the pure ``RT1`` network and ``RT1Policy``, LeRobot's face of it.

A step's data flow, top to bottom: the preprocessor (``processor_rt1``: normalize, frames to float, embed
the instruction, bin the actions) -> ``RT1Policy`` (checks the batch, keeps each env's ``FrameHistory``,
the loss) -> ``RT1`` (frames -> tokens -> logits) -> action tokens (argmax) -> the postprocessor (un-bin,
unnormalize).

Shapes: B batch, T history frames, K cameras, N tokens per frame (K x 8 image tokens, plus one state
token if enabled), A action dimensions, V bins per dimension, D token width.

One batch's path: cameras (B, T, 3, H, W) and the instruction embedding (B, 512)
-> FiLM-EfficientNet (per frame and camera) -> TokenLearner -> frame tokens (B, T, N, D)
-> sequence of T x (N image tokens + A action slots) -> transformer -> logits (B, T, A, V).
"""

import contextlib
import logging
from pathlib import Path

import safetensors
import torch
import torch.nn.functional as F
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, ACTION_TOKENS, OBS_STATE
from torch import Tensor, nn

from lerobot_rt1.action_tokenizer import ActionTokenizer
from lerobot_rt1.augmentation import random_shift
from lerobot_rt1.configuration_rt1 import RT1Config
from lerobot_rt1.cpu_speed import apply_cpu_speedups
from lerobot_rt1.film_efficientnet import FiLMEfficientNet
from lerobot_rt1.fine_tune import dataset_layout, fine_tune_onto, layout_changes
from lerobot_rt1.history import FrameHistory, pad_window
from lerobot_rt1.initialization import init_rt1
from lerobot_rt1.instruction_embedding import EMBEDDING_DIM, shared_embedder
from lerobot_rt1.legacy import warn_if_legacy
from lerobot_rt1.token_learner import TokenLearner
from lerobot_rt1.transformer import Transformer, rt1_attention_mask

OBS_INSTRUCTION = "observation.language.embedding"
"""Batch key of the (B, 512) instruction embedding written by the preprocessor."""

OBS_NO_INSTRUCTION = "observation.language.missing"
"""Batch key of a (B,) bool mask the preprocessor writes when some observations came without a ``task``:
the policy gives those its default instruction (``RT1Config.instruction``, or its one training task)."""

logger = logging.getLogger(__name__)


class RT1(nn.Module):
    """Pure RT-1 network: tensors in, action-token logits out. Knows nothing about LeRobot batches."""

    def __init__(self, config: RT1Config, backbone_weights: bool = True):
        """``backbone_weights=False`` skips ``pretrained_backbone_weights`` (a checkpoint overwrites them)."""
        super().__init__()
        self.config = config
        self.vision = FiLMEfficientNet(
            backbone=config.vision_backbone,
            weights=config.pretrained_backbone_weights if backbone_weights else None,
            out_dim=config.token_dim,
            context_dim=EMBEDDING_DIM,
            image_size=tuple(config.image_size),
            padding=config.backbone_padding,
            use_film=config.use_film,
            stochastic_depth=config.backbone_stochastic_depth,
            mean=tuple(config.image_mean),
            std=tuple(config.image_std),
            batch_norm_eps=config.batch_norm_eps,
        )
        self.token_learner = (
            TokenLearner(config.token_dim, config.num_image_tokens, config.token_learner_hidden_dim)
            if config.use_token_learner
            else None
        )
        if config.use_state:
            self.state_proj = nn.Linear(config.robot_state_feature.shape[0], config.token_dim)
        self.action_dim = config.action_dim
        self.tokens_per_frame = config.tokens_per_frame
        step = self.tokens_per_frame + self.action_dim
        self.transformer = Transformer(
            dim=config.dim_model,
            token_dim=config.token_dim,
            num_layers=config.num_layers,
            num_heads=config.num_heads,
            head_dim=config.head_dim,
            ff_dim=config.dim_feedforward,
            ff_kind=config.feed_forward,
            dropout=config.dropout,
            vocab_size=config.num_bins,
            max_len=config.n_obs_steps * step,
        )
        if config.autoregressive:
            self.action_embedding = nn.Embedding(config.num_bins, config.token_dim)
        mask = rt1_attention_mask(config.n_obs_steps, self.tokens_per_frame, self.action_dim, config.autoregressive)
        self.register_buffer("attention_mask", mask, persistent=False)
        # The logit of action dim k at frame t is read one position before its slot: k = 0 reads the
        # frame's last image token, k >= 1 reads action slot k - 1 (``transformer_network.py``).
        t = torch.arange(config.n_obs_steps)[:, None]
        k = torch.arange(self.action_dim)[None, :]
        self.register_buffer("readout_index", (t * step + self.tokens_per_frame - 1 + k).flatten(), persistent=False)
        if config.initialization == "rt1_official":
            init_rt1(self)
        apply_cpu_speedups(self, config)
        if config.compile_model:
            # Compiled in place: parameter names, and so checkpoints, stay those of the eager model.
            self.vision.compile_network(backend=config.compile_backend)
            for part in (self.token_learner, self.transformer):
                if part is not None:
                    part.compile(backend=config.compile_backend)

    def encode_frames(self, images: list[Tensor], instruction: Tensor, state: Tensor | None = None) -> Tensor:
        """Tokens of each frame, computed independently per frame.

        images: K tensors (B, T, 3, H, W) in [0, 1]; instruction: (B, 512); state: (B, T, S) or None.
        Returns (B, T, N, D).
        """
        b, t = images[0].shape[:2]
        context = instruction.repeat_interleave(t, dim=0)
        tokens = []
        for cam in images:
            if self.training and any(self.config.random_shift):
                cam = random_shift(cam, self.config.random_shift)
            grid = self.vision(cam.flatten(0, 1), context)  # (B*T, D, h, w)
            grid = grid.flatten(2).transpose(1, 2)  # (B*T, h*w, D)
            if self.token_learner is not None:
                grid = self.token_learner(grid)
            tokens.append(grid.unflatten(0, (b, t)))
        if self.config.use_state:
            tokens.append(self.state_proj(state).unsqueeze(2))
        return torch.cat(tokens, dim=2)

    def decode(
        self,
        frame_tokens: Tensor,
        action_tokens: Tensor | None = None,
        pad: Tensor | None = None,
        last_frame_only: bool = False,
    ) -> Tensor:
        """Frame tokens (B, T, N, D) -> logits (B, T, A, V) in one transformer pass
        ((B, 1, A, V) for the last frame only with ``last_frame_only``).

        Action-slot inputs are zero, as in the official implementation (its action-token embedding is
        overwritten with zeros). With ``autoregressive=True`` they embed ``action_tokens`` (B, T, A)
        (teacher forcing); slots of padded frames (``pad`` (B, T) True) stay zero.
        """
        b, t, n, d = frame_tokens.shape
        if self.config.autoregressive and action_tokens is not None:
            slots = self.action_embedding(action_tokens)
            if pad is not None:
                slots = slots.masked_fill(pad[:, :, None, None], 0.0)
        else:
            slots = frame_tokens.new_zeros(b, t, self.action_dim, d)
        sequence = torch.cat([frame_tokens, slots], dim=2).flatten(1, 2)  # (B, T*(N+A), D)
        length = sequence.shape[1]
        readout = self.readout_index[(t - 1) * self.action_dim : t * self.action_dim] if last_frame_only else (
            self.readout_index[: t * self.action_dim]
        )
        logits = self.transformer(sequence, self.attention_mask[:length, :length], readout)
        return logits.view(b, -1, self.action_dim, logits.shape[-1])

    def forward(
        self,
        images: list[Tensor],
        instruction: Tensor,
        state: Tensor | None = None,
        action_tokens: Tensor | None = None,
        pad: Tensor | None = None,
    ) -> Tensor:
        """images: K x (B, T, 3, H, W); instruction (B, 512) -> logits (B, T, A, V)."""
        return self.decode(self.encode_frames(images, instruction, state), action_tokens, pad)


def _check_same_action(config: RT1Config, saved: RT1Config, checkpoint: str) -> None:
    """The action size asked for (``make_policy`` sets it from the env at ``lerobot-eval``) must be the
    checkpoint's own: fail before the first step, naming both. (Cameras: LeRobot's
    ``validate_visual_features_consistency``, then the preprocessor's observation check.)"""
    if saved.action_feature is not None and config.action_feature is not None and (
        saved.action_dim != config.action_dim
    ):
        raise ValueError(
            f"The checkpoint {checkpoint} was trained for a {saved.action_dim}-d `{ACTION}`, but this policy is "
            f"configured (e.g. from the env's features) for a {config.action_dim}-d action. Evaluate it in an env "
            "with the same action space (fine-tune it onto another with lerobot-train --policy.path)."
        )


class RT1Policy(PreTrainedPolicy):
    """RT-1 as a LeRobot policy: preprocessed batches in, action tokens out (the postprocessor un-bins them).

    ``forward`` trains on every frame of the window (cross-entropy over T x A tokens, padded frames
    masked). ``select_action`` takes single frames (B, 3, H, W) of B environments, encodes only the new
    frame into each environment's ``FrameHistory`` and returns this step's tokens (B, A).
    """

    config_class = RT1Config
    name = "rt1"

    def __init__(self, config: RT1Config, dataset_meta=None, backbone_weights: bool = True, **kwargs):
        """``dataset_meta`` (``make_policy`` passes the training data's): its fps and tasks are recorded in
        ``config`` (``dataset_fps``, ``dataset_tasks``), the config ``make_policy`` has just filled with the
        data's features and ``action_feature_names``, so that ``config.json`` and ``train_config.json`` say
        the same. ``backbone_weights=False`` builds without ``pretrained_backbone_weights``, as
        ``from_pretrained`` does."""
        if dataset_meta is not None:
            tasks = dataset_meta.tasks  # LeRobot's: a DataFrame indexed by the task strings
            tasks = tasks if callable(getattr(tasks, "index", None)) else tasks.index
            config.dataset_fps = float(dataset_meta.fps)
            config.dataset_tasks = [str(task) for task in tasks]
        super().__init__(config)
        config.validate_features()
        self.model = RT1(config, backbone_weights=backbone_weights)
        self.action_tokenizer = ActionTokenizer(
            config.action_dim, config.num_bins, config.discrete_actions, config.action_binning,
            config.discrete_action_decoding,
        )
        # Action token k predicts action dim ``token_order[k]``; the batch's tokens and the policy's outputs
        # are in action-dim order, the model's in token order.
        order = config.action_token_order or list(range(config.action_dim))
        self.reorders = order != list(range(config.action_dim))
        self.register_buffer("token_order", torch.tensor(order), persistent=False)
        self.register_buffer("dim_order", torch.argsort(torch.tensor(order)), persistent=False)
        valid = self.action_tokenizer.valid_logits_mask()
        if config.discrete_action_decoding == "rt1_official":
            valid = torch.ones_like(valid)  # argmax over every token (the detokenizer reads a stray one as 0)
        self.register_buffer("valid_tokens", valid[order], persistent=False)
        self._default_embedding: tuple[str | None, Tensor] | None = None  # (text, its embedding), made on first use
        self._use_stride(config.history_stride)

    def _use_stride(self, stride: int) -> None:
        """Closed loop with ``stride`` control ticks from one history frame to the next."""
        self.stride = stride
        self.hold = stride > 1 and self.config.history_stride_control == "hold"
        self.history = FrameHistory(self.config.n_obs_steps, 1 if self.hold else stride,
                                    grow=self.config.history_warmup == "grow")
        self._held: Tensor | None = None  # with ``hold``: the action repeated until the next spaced frame
        self._ticks = 0

    def set_control_rate(self, fps: float) -> int:
        """Act at ``fps`` observations a second (one ``select_action`` per tick) with the history spaced in
        seconds as in training (``history_stride`` frames of the ``dataset_fps`` data); returns the ticks
        between history frames at that rate. E.g. fractal data (3 fps, stride 1) on a 30 Hz loop: 10; 30 fps
        data with ``history_stride=10`` served at 3 Hz: 1. A rate that does not divide into the spacing is
        an error naming both; without ``dataset_fps`` (a policy made without a dataset) nothing changes."""
        if self.config.dataset_fps is None:
            logger.warning("RT-1: this checkpoint does not say its training fps; its history is used as saved "
                            "(history_stride=%d ticks).", self.config.history_stride)
            return self.stride
        spacing = self.config.history_stride / self.config.dataset_fps
        ticks = spacing * fps
        if ticks < 1 - 1e-6 or abs(ticks - round(ticks)) > 1e-6:
            rates = ", ".join(f"{self.config.dataset_fps / self.config.history_stride * k:g}" for k in (1, 2, 5, 10))
            raise ValueError(
                f"RT-1 was trained with history frames {spacing:.3g} s apart ({self.config.dataset_fps:g} fps data, "
                f"history_stride={self.config.history_stride}); at {fps:g} Hz that is {ticks:.3g} ticks. Run it at "
                f"a rate whose ticks divide that spacing, e.g. {rates} Hz."
            )
        self._use_stride(round(ticks))
        return self.stride

    def get_optim_params(self):
        return self.parameters()

    def reset(self) -> None:
        """Clear every environment's history (LeRobot calls it when a rollout starts)."""
        self.history.clear()
        self._held, self._ticks = None, 0

    def _inputs(self, batch: dict[str, Tensor], time_axis: bool) -> tuple[list[Tensor], Tensor, Tensor | None]:
        """Cameras K x (B, T, 3, H, W), the instruction (B, 512) and the state (B, T, S) or None, checked.
        Single frames (``time_axis=False``) get a time axis of 1."""
        layout = "(B, T, 3, H, W)" if time_axis else "(B, 3, H, W)"
        images = []
        for key in self.config.image_features:
            if key not in batch:
                raise KeyError(
                    f"Camera `{key}` the policy was trained with is missing from the batch; got keys "
                    f"{sorted(k for k in batch if k.startswith('observation.'))}."
                )
            image = batch[key]
            if image.dim() != (5 if time_axis else 4) or image.shape[-3] != 3 or not image.is_floating_point():
                raise ValueError(
                    f"Camera `{key}` must be float {layout} in [0, 1], got {image.dtype} {tuple(image.shape)}; "
                    "the RT-1 preprocessor converts uint8 and channel-last frames."
                )
            images.append(image if time_axis else image.unsqueeze(1))

        key = self.config.instruction_key or OBS_INSTRUCTION
        if key not in batch:
            if self.config.instruction_key is None:
                raise KeyError(
                    f"RT-1 needs the instruction embedding `{key}` in the batch; run the policy's preprocessor "
                    "(make_rt1_pre_post_processors), which embeds `task`."
                )
            raise KeyError(
                f"This RT-1 takes its instruction as a precomputed {EMBEDDING_DIM}-d vector `{key}` "
                "(instruction_key), missing from the batch. Give it, or let the preprocessor embed `task` with a "
                "TF-Hub sentence encoder (instruction_embedder='tfhub' and instruction_embedder_path; a converted "
                "Google checkpoint: `python -m lerobot_rt1.google.convert ... --instruction-embedder-path DIR`)."
            )
        instruction = batch[key]
        if instruction.dim() == 1:  # one unbatched embedding (custom keys are not batched by LeRobot)
            instruction = instruction.unsqueeze(0)
        if instruction.shape[-1] != EMBEDDING_DIM or instruction.dim() > 3:
            raise ValueError(
                f"`{key}` must be (B, {EMBEDDING_DIM}) or (B, T, {EMBEDDING_DIM}), got {tuple(instruction.shape)}."
            )
        instruction = instruction[:, -1] if instruction.dim() == 3 else instruction
        missing = batch.get(OBS_NO_INSTRUCTION)
        if missing is not None and bool(missing.any()):
            instruction = instruction.clone()
            instruction[missing.to(instruction.device)] = self._default_instruction().to(instruction)

        state = None
        if self.config.use_state:
            if OBS_STATE not in batch:
                raise KeyError(f"`{OBS_STATE}` is missing from the batch (the policy was trained with use_state=True).")
            state = batch[OBS_STATE] if time_axis else batch[OBS_STATE].unsqueeze(1)
        return images, instruction, state

    def _default_instruction(self) -> Tensor:
        """The (512,) instruction given to observations without one: the embedding of ``config.instruction``,
        else of the one task of the training data; a policy trained on several tasks has none to choose (an
        error says how to give one); one made without tasks (a converted Google checkpoint) gets a zero vector,
        what the official callers pass when there is no instruction (never the embedding of an empty string)."""
        text = self.config.instruction
        if text is None and len(self.config.dataset_tasks) > 1:
            tasks = self.config.dataset_tasks
            shown = ", ".join(repr(t) for t in tasks[:5]) + (f" and {len(tasks) - 5} more" if len(tasks) > 5 else "")
            raise ValueError(
                f"No instruction (the observation has no `task`): this RT-1 was trained on {len(tasks)} tasks "
                f"({shown}). Give it one: --policy.instruction=\"...\" (lerobot-eval, lerobot-rollout) or "
                "--task=\"...\" (lerobot-rollout, the robot client).")
        if text is None and self.config.dataset_tasks:
            text = self.config.dataset_tasks[0]
        if self._default_embedding is None or self._default_embedding[0] != text:  # (asked at every step)
            if text is None:
                embedding = torch.zeros(EMBEDDING_DIM)
            else:
                embedding = shared_embedder(self.config.instruction_embedder, self.config.instruction_embedder_path)(
                    [text])[0]
            self._default_embedding = (text, embedding)
        return self._default_embedding[1]

    def _window(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        keys = [*self.config.image_features, ACTION_TOKENS] + ([OBS_STATE] if self.config.use_state else [])
        return pad_window(batch, keys, self.config.n_obs_steps, f"{ACTION}_is_pad")

    # ---- training ------------------------------------------------------------------------------

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        """Cross-entropy over all T x A action tokens of the window, padded frames masked out."""
        if ACTION_TOKENS not in batch:
            raise KeyError(
                f"`{ACTION_TOKENS}` missing from the training batch: the RT-1 preprocessor's action "
                "tokenizer writes it from `action`."
            )
        batch = self._window(batch)
        targets = batch[ACTION_TOKENS]  # (B, T, A), in token order from here on
        if self.reorders:
            targets = targets[..., self.token_order]
        b, t, a = targets.shape
        pad = batch.get(f"{ACTION}_is_pad")
        pad = torch.zeros(b, t, dtype=torch.bool, device=targets.device) if pad is None else pad.bool()
        logits = self.model(*self._inputs(batch, time_axis=True), action_tokens=targets, pad=pad)
        ce = F.cross_entropy(logits.flatten(0, 2).float(), targets.flatten(), reduction="none").view(b, t, a)
        valid = (~pad).unsqueeze(-1).expand_as(ce).float()
        per_sample = (ce * valid).sum((1, 2)) / valid.sum((1, 2)).clamp(min=1)
        loss = per_sample if reduction == "none" else (ce * valid).sum() / valid.sum().clamp(min=1)
        with torch.no_grad():
            accuracy = ((logits.argmax(-1) == targets).float() * valid).sum() / valid.sum().clamp(min=1)
        info = {"ce": loss.mean().item(), "token_acc": accuracy.item()}
        if "action.num_clipped" in batch:
            info["clipped"] = float(batch["action.num_clipped"])
        return loss, info

    # ---- inference -----------------------------------------------------------------------------

    def _valid_only(self, logits: Tensor) -> Tensor:
        """(..., A, V) logits (token order) with the tokens a dimension may not take (beyond a discrete dim's
        classes, unless ``discrete_action_decoding='rt1_official'``) at -inf."""
        return logits.masked_fill(~self.valid_tokens, float("-inf"))

    def _in_dim_order(self, tokens: Tensor, axis: int = -1) -> Tensor:
        """Token-order (..., A[, V]) -> action-dim order along ``axis``."""
        return tokens.index_select(axis, self.dim_order) if self.reorders else tokens

    def _precision(self) -> contextlib.AbstractContextManager:
        """Acting in float32 unless ``config.amp_acting`` (``lerobot-eval`` wraps the rollout in autocast when
        ``use_amp`` is set)."""
        if self.config.use_amp and not self.config.amp_acting:
            return torch.autocast(self.valid_tokens.device.type, enabled=False)
        return contextlib.nullcontext()

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """Single-frame observations of B environments -> this step's action tokens (B, A)."""
        return self.predict_action_chunk(batch)[:, 0]

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """This step's action tokens (B, 1, A).

        Single frames (cameras (B, 3, H, W)) use and update the history, as ``select_action``: one call per
        control tick. With ``history_stride_control="hold"`` only every ``history_stride``-th tick encodes its
        frame and runs the model; the ticks between repeat that action. A whole window (cameras
        (B, T, 3, H, W), already spaced) is decoded on its own and leaves the history untouched.
        """
        with self._precision():
            if batch[next(iter(self.config.image_features))].dim() == 5:
                if self.config.autoregressive:
                    raise NotImplementedError(
                        "The autoregressive ablation decodes from its own past actions: use select_action step by step."
                    )
                frames = self.model.encode_frames(*self._inputs(self._window(batch), time_axis=True))
                return self._in_dim_order(self._valid_only(self.model.decode(frames, last_frame_only=True)).argmax(-1))
            if not self.hold:
                return self._act(batch)
            batch_size = batch[next(iter(self.config.image_features))].shape[0]
            if self._held is None or self._held.shape[0] != batch_size or self._ticks % self.stride == 0:
                self._held, self._ticks = self._act(batch), 0
            self._ticks += 1
            return self._held

    def _act(self, batch: dict[str, Tensor]) -> Tensor:
        """Push this tick's frame and decode: tokens (B, 1, A)."""
        frames = self._push_frame(batch)
        if self.config.autoregressive:
            return self._in_dim_order(self._decode_autoregressive(frames).unsqueeze(1))
        return self._in_dim_order(self._valid_only(self.model.decode(frames, last_frame_only=True)).argmax(-1))

    @torch.no_grad()
    def step_logits(self, batch: dict[str, Tensor]) -> Tensor:
        """Like ``select_action`` (same history), but this step's logits (B, A, V) in action-dim order,
        discrete dims limited to their classes (``discrete_action_decoding='classes'``); their argmax is
        ``select_action``'s tokens. Every call encodes its frame, as an acting
        tick (with ``hold``, call it on the spaced frames only). Not for the autoregressive ablation."""
        if self.config.autoregressive:
            raise NotImplementedError("step_logits: the autoregressive ablation decodes one dimension at a time.")
        with self._precision():
            logits = self._valid_only(self.model.decode(self._push_frame(batch), last_frame_only=True)[:, -1])
            return self._in_dim_order(logits, axis=1)

    def _push_frame(self, batch: dict[str, Tensor]) -> Tensor:
        """Encode each environment's new frame into its history; returns the history's tokens (B, T, N, D)."""
        images, instruction, state = self._inputs(batch, time_axis=False)
        for tensor, name in zip([*images, instruction, state], [*self.config.image_features, "instruction", OBS_STATE],
                                strict=True):
            if tensor is not None and not bool(torch.isfinite(tensor).all()):
                raise ValueError(f"Non-finite values (NaN/inf) in the observation `{name}`.")
        return self.history.push(self.model.encode_frames(images, instruction, state))

    def _decode_autoregressive(self, frames: Tensor) -> Tensor:
        """The paper's ablation: one transformer pass per action dimension; (B, A) tokens in token order."""
        actions, pad = self.history.action_window(self.config.action_dim)
        for k in range(self.config.action_dim):
            logits = self.model.decode(frames, actions, pad, last_frame_only=True)
            actions[:, -1, k] = self._valid_only(logits[:, -1]).argmax(-1)[:, k]
        self.history.actions, self.history.actions_pad = actions, pad
        return actions[:, -1]

    # ---- saving and loading --------------------------------------------------------------------

    def generate_model_card(self, dataset_repo_id: str, model_type: str, license: str | None, tags: list[str] | None,
                            cfg=None, dataset_meta=None):
        """LeRobot's card (``push_model_to_hub``) with RT-1's section: what differs from RT-1, the inputs."""
        from lerobot_rt1.model_card import rt1_section

        card = super().generate_model_card(dataset_repo_id, model_type, license, tags, cfg, dataset_meta)
        card.text = f"{card.text.rstrip()}\n\n{rt1_section(self.config)}"
        return card

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path: str | Path, *, config: RT1Config | None = None,
                        strict: bool = True, **kwargs) -> "RT1Policy":
        """LeRobot's loader, with four differences: a lerobot_policy_rt1 0.1 checkpoint loads
        (``legacy``); made for a dataset of another layout (``lerobot-train --policy.path`` passes
        ``dataset_meta``: other cameras, action size or action names) it is a new policy for that layout,
        started from every tensor that carries over (``fine_tune``); otherwise a ``config`` passed in
        (``lerobot-eval`` builds it from the env) must have the checkpoint's action size; and the backbone's
        ImageNet weights are never downloaded, since the checkpoint holds every weight. ``strict`` (default
        True: every key must match, never a half-loaded policy) is LeRobot's."""
        hub = {k: kwargs[k] for k in ("force_download", "resume_download", "proxies", "token", "cache_dir",
                                      "local_files_only", "revision") if k in kwargs}
        saved = RT1Config.from_pretrained(pretrained_name_or_path, **hub)
        if config is None:
            config = saved
        else:
            dataset_meta = kwargs.get("dataset_meta")
            if dataset_meta is not None:
                features, names = dataset_layout(dataset_meta)
                changes = layout_changes(saved, features, names)
                if changes:
                    warn_if_legacy(pretrained_name_or_path)
                    return fine_tune_onto(cls, pretrained_name_or_path, saved, config, dataset_meta, features, names,
                                          changes, hub)
                if config.action_name_map:
                    raise ValueError("`action_name_map` is for fine-tuning onto data of another layout; this "
                                     "dataset has the checkpoint's own. Leave it out.")
            _check_same_action(config, saved, str(pretrained_name_or_path))
        warn_if_legacy(pretrained_name_or_path)
        return super().from_pretrained(pretrained_name_or_path, config=config, strict=strict, backbone_weights=False,
                                       **kwargs)

    @classmethod
    def _load_as_safetensor(cls, model: "RT1Policy", model_file: str, map_location: str, strict: bool
                            ) -> "RT1Policy":
        """LeRobot's loader, its errors (a truncated file; keys or shapes that do not match the config) naming
        the file."""
        try:
            return super()._load_as_safetensor(model, model_file, map_location, strict)
        except (safetensors.SafetensorError, RuntimeError, OSError) as e:
            try:  # (torch names the first kind of mismatch it meets; the keys on both sides say all of it)
                with safetensors.safe_open(model_file, framework="pt") as f:
                    saved = set(f.keys())
                expected = set(model.state_dict())
                keys = f" Missing keys {sorted(expected - saved)[:5]}, unexpected keys {sorted(saved - expected)[:5]}."
            except (safetensors.SafetensorError, OSError):
                keys = ""
            raise ValueError(f"Could not load RT-1 weights from {model_file} (does the checkpoint's config.json "
                             f"match its weights?): {e}{keys}") from e
