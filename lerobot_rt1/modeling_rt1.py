"""RT-1: a thin LeRobot-facing ``RT1Policy`` around the pure ``RT1`` model.

Shapes: B batch, T history frames, K cameras, N tokens per frame (K x 8 image tokens, plus one state
token if enabled), A action dimensions, V bins per dimension, D token width.

One batch's path: cameras (B, T, 3, H, W) and the instruction embedding (B, 512)
-> FiLM-EfficientNet (per frame and camera) -> TokenLearner -> frame tokens (B, T, N, D)
-> sequence of T x (N image tokens + A action slots) -> transformer -> logits (B, T, A, V).
"""

from __future__ import annotations

import contextlib
import contextvars
import json
import logging
import os
from collections.abc import Iterator
from pathlib import Path

import safetensors
import torch
import torch.nn.functional as F
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, ACTION_TOKENS, OBS_STATE
from safetensors.torch import load_file
from torch import Tensor, nn

from lerobot_rt1.action_tokenizer import ActionTokenizer
from lerobot_rt1.augmentation import random_shift
from lerobot_rt1.configuration_rt1 import RT1Config
from lerobot_rt1.cpu_memory import keep_freed_memory
from lerobot_rt1.film_efficientnet import FiLMEfficientNet
from lerobot_rt1.instruction_embedding import EMBEDDING_DIM
from lerobot_rt1.model_card import checkpoint_step, dataset_summary, model_card
from lerobot_rt1.token_learner import TokenLearner
from lerobot_rt1.transformer import Transformer, rt1_attention_mask

OBS_INSTRUCTION = "observation.language.embedding"
"""Batch key of the (B, 512) instruction embedding written by the preprocessor."""

_skip_backbone_download = contextvars.ContextVar("rt1_skip_backbone_download", default=False)


@contextlib.contextmanager
def _no_backbone_download() -> Iterator[None]:
    token = _skip_backbone_download.set(True)
    try:
        yield
    finally:
        _skip_backbone_download.reset(token)


class RT1(nn.Module):
    """Pure RT-1 network: tensors in, action-token logits out. Knows nothing about LeRobot batches."""

    def __init__(self, config: RT1Config):
        super().__init__()
        self.config = config
        weights = None if _skip_backbone_download.get() else config.pretrained_backbone_weights
        self.vision = FiLMEfficientNet(
            backbone=config.vision_backbone,
            weights=weights,
            out_dim=config.dim_model,
            context_dim=EMBEDDING_DIM,
            image_size=tuple(config.image_size),
            padding=config.backbone_padding,
            use_film=config.use_film,
            stochastic_depth=config.backbone_stochastic_depth,
            cpu_tap_grad=config.cpu_depthwise_tap_grad,
        )
        self.token_learner = (
            TokenLearner(config.dim_model, config.num_image_tokens, config.token_learner_hidden_dim)
            if config.use_token_learner
            else None
        )
        if config.use_state:
            self.state_proj = nn.Linear(config.robot_state_feature.shape[0], config.dim_model)
        self.action_dim = config.action_dim
        self.tokens_per_frame = config.tokens_per_frame
        step = self.tokens_per_frame + self.action_dim
        self.transformer = Transformer(
            dim=config.dim_model,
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
            self.action_embedding = nn.Embedding(config.num_bins, config.dim_model)
        mask = rt1_attention_mask(config.n_obs_steps, self.tokens_per_frame, self.action_dim, config.autoregressive)
        self.register_buffer("attention_mask", mask, persistent=False)
        # The logit of action dim k at frame t is read one position before its slot: k = 0 reads the
        # frame's last image token, k >= 1 reads action slot k - 1 (``transformer_network.py``).
        t = torch.arange(config.n_obs_steps)[:, None]
        k = torch.arange(self.action_dim)[None, :]
        self.register_buffer("readout_index", (t * step + self.tokens_per_frame - 1 + k).flatten(), persistent=False)
        if config.use_compile:
            # Compiled in place: parameter names, and so checkpoints, stay those of the eager model.
            self.vision.compile(backend=config.compile_backend)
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


def _check_checkpoint_features(config: RT1Config, saved_config_file: Path) -> None:
    """The action size and cameras asked for (e.g. by an env at ``lerobot-eval``) must be the
    checkpoint's own: fail before the first step, naming both."""
    if not saved_config_file.is_file():
        return
    saved = json.loads(saved_config_file.read_text())
    saved_action = (saved.get("output_features") or {}).get(ACTION, {}).get("shape")
    if saved_action is not None and list(saved_action) != [config.action_dim]:
        raise ValueError(
            f"The checkpoint {saved_config_file.parent} was trained for a {saved_action[0]}-d `{ACTION}`, but "
            f"this policy is configured (e.g. from the env's features) for a {config.action_dim}-d action. "
            "Evaluate it in an env with the same action space."
        )
    saved_cameras = sorted(k for k, v in (saved.get("input_features") or {}).items() if v.get("type") == "VISUAL")
    if saved_cameras and saved_cameras != sorted(config.image_features):
        raise ValueError(
            f"The checkpoint {saved_config_file.parent} was trained with cameras {saved_cameras}, but this "
            f"policy is configured with {sorted(config.image_features)}."
        )


class RT1Policy(PreTrainedPolicy):
    """RT-1 as a LeRobot policy.

    ``forward`` trains on every frame of the 6-frame window (cross-entropy over T x A tokens, masked
    by ``action_is_pad``). ``select_action`` takes single frames (no time axis) for a batch of
    environments, keeps a ring of the last ``n_obs_steps`` frames' **tokens** per environment (each
    call encodes only the new frame; the first frame of an episode fills the whole history, as the
    dataset pads), and returns the current step's action tokens (B, A). The postprocessor turns
    tokens into actions.
    """

    config_class = RT1Config
    name = "rt1"

    def __init__(self, config: RT1Config, **kwargs):
        super().__init__(config)
        config.validate_features()
        if config.cpu_keep_freed_memory and torch.device(config.device or "cpu").type == "cpu":
            keep_freed_memory()
        self.model = RT1(config)
        self.action_tokenizer = ActionTokenizer(
            config.action_dim, config.num_bins, config.discrete_actions, config.action_binning
        )
        self.register_buffer(
            "valid_tokens", self.action_tokenizer.valid_logits_mask(), persistent=False
        )
        self._amp_checked = False
        self._dataset = dataset_summary(kwargs.get("dataset_meta"))  # for the model card
        self.reset()

    def get_optim_params(self):
        return self.parameters()

    def _check_autocast(self, device: torch.device) -> None:
        """Say once if ``use_amp`` is set but nothing runs this forward under autocast (lerobot-train does,
        through Accelerate), or if this CPU has no native bfloat16, where autocast is slower than float32."""
        self._amp_checked = True
        if not torch.is_autocast_enabled(device.type):
            logging.warning("RT-1: use_amp=True, but forward runs without autocast on %s: training in float32.",
                            device.type)
        elif device.type == "cpu" and not torch.ops.mkldnn._is_mkldnn_bf16_supported():
            logging.warning("RT-1: this CPU has no native bfloat16 (AVX-512 BF16 / AMX): autocast is slower than "
                            "float32 here.")

    def reset(self) -> None:
        """Clear the per-environment history (called by LeRobot at every rollout start)."""
        self._frame_tokens: Tensor | None = None  # (B, T, N, D)
        self._past_actions: Tensor | None = None  # (B, T, A), autoregressive ablation only
        self._past_pad: Tensor | None = None  # (B, T)

    # ---- batch adaptation ------------------------------------------------------------------

    def _instruction(self, batch: dict[str, Tensor]) -> Tensor:
        key = self.config.instruction_key or OBS_INSTRUCTION
        if key not in batch:
            raise KeyError(
                f"RT-1 needs the instruction embedding `{key}` in the batch; run the policy's "
                "preprocessor (make_rt1_pre_post_processors), which embeds `task`."
            )
        instruction = batch[key]
        if instruction.dim() == 1:  # one unbatched embedding (custom keys are not batched by LeRobot)
            instruction = instruction.unsqueeze(0)
        if instruction.shape[-1] != EMBEDDING_DIM or instruction.dim() > 3:
            raise ValueError(
                f"`{key}` must be (B, {EMBEDDING_DIM}) or (B, T, {EMBEDDING_DIM}), got {tuple(instruction.shape)}."
            )
        return instruction[:, -1] if instruction.dim() == 3 else instruction

    def _images(self, batch: dict[str, Tensor], time_axis: bool) -> list[Tensor]:
        """Camera tensors as float (B, T, 3, H, W) in [0, 1]. uint8 frames are scaled by 1/255 and
        channel-last frames (..., H, W, 3) are permuted; anything else that is not RGB is an error."""
        images = []
        for key in self.config.image_features:
            if key not in batch:
                raise KeyError(
                    f"Camera `{key}` the policy was trained with is missing from the batch; got keys "
                    f"{sorted(k for k in batch if k.startswith('observation.'))}."
                )
            image = batch[key]
            expected = 5 if time_axis else 4
            if image.dim() != expected:
                layout = "(B, T, 3, H, W)" if time_axis else "(B, 3, H, W)"
                raise ValueError(f"Camera `{key}` must be {layout}, got shape {tuple(image.shape)}.")
            if image.shape[-3] != 3 and image.shape[-1] == 3:
                image = image.movedim(-1, -3)
            if image.shape[-3] != 3:
                raise ValueError(f"Camera `{key}` must have 3 (RGB) channels, got shape {tuple(image.shape)}.")
            if image.dtype == torch.uint8:
                image = image.float() / 255.0
            elif not image.is_floating_point():
                raise TypeError(f"Camera `{key}` must be float in [0, 1] or uint8, got {image.dtype}.")
            images.append(image if time_axis else image.unsqueeze(1))
        return images

    def _state(self, batch: dict[str, Tensor], time_axis: bool) -> Tensor | None:
        if not self.config.use_state:
            return None
        if OBS_STATE not in batch:
            raise KeyError(f"`{OBS_STATE}` is missing from the batch (the policy was trained with use_state=True).")
        state = batch[OBS_STATE]
        return state if time_axis else state.unsqueeze(1)

    def _pad_history(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """Windows shorter than ``n_obs_steps`` (an episode's first steps) are front-padded by repeating
        their first frame and flagged in ``action_is_pad``, exactly as LeRobot's dataset pads them."""
        first = batch[next(iter(self.config.image_features))]
        t, window = first.shape[1], self.config.n_obs_steps
        if t == window:
            return batch
        if t > window:
            raise ValueError(f"Got a window of {t} frames; this policy was built for n_obs_steps={window}.")
        index = torch.clamp(torch.arange(window, device=first.device) - (window - t), min=0)
        padded = dict(batch)
        keys = [*self.config.image_features, ACTION_TOKENS] + ([OBS_STATE] if self.config.use_state else [])
        for key in keys:
            if key in batch:
                padded[key] = batch[key].index_select(1, index)
        pad = batch.get(f"{ACTION}_is_pad")
        pad = torch.zeros(first.shape[0], t, dtype=torch.bool, device=first.device) if pad is None else pad.bool()
        padded[f"{ACTION}_is_pad"] = torch.cat(
            [torch.ones(first.shape[0], window - t, dtype=torch.bool, device=first.device), pad], dim=1
        )
        return padded

    @staticmethod
    def _check_finite(tensors: list[Tensor | None], names: list[str]) -> None:
        for tensor, name in zip(tensors, names, strict=True):
            if tensor is not None and not bool(torch.isfinite(tensor).all()):
                raise ValueError(f"Non-finite values (NaN/inf) in the observation `{name}`.")

    # ---- training ------------------------------------------------------------------------------

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        """Cross-entropy over all T x A action tokens of the window, padded frames masked out."""
        if ACTION_TOKENS not in batch:
            raise KeyError(
                f"`{ACTION_TOKENS}` missing from the training batch: the RT-1 preprocessor's action "
                "tokenizer writes it from `action`."
            )
        if self.config.use_amp and not self._amp_checked:
            self._check_autocast(batch[ACTION_TOKENS].device)
        batch = self._pad_history(batch)
        targets = batch[ACTION_TOKENS]  # (B, T, A)
        b, t, a = targets.shape
        pad = batch.get(f"{ACTION}_is_pad")
        pad = torch.zeros(b, t, dtype=torch.bool, device=targets.device) if pad is None else pad.bool()
        logits = self.model(
            self._images(batch, time_axis=True),
            self._instruction(batch),
            self._state(batch, time_axis=True),
            action_tokens=targets,
            pad=pad,
        )
        ce = F.cross_entropy(logits.flatten(0, 2).float(), targets.flatten(), reduction="none").view(b, t, a)
        valid = (~pad).unsqueeze(-1).expand_as(ce).float()
        per_sample = (ce * valid).sum((1, 2)) / valid.sum((1, 2)).clamp(min=1)
        loss = per_sample if reduction == "none" else (ce * valid).sum() / valid.sum().clamp(min=1)
        with torch.no_grad():
            correct = (logits.argmax(-1) == targets).float()
            accuracy = (correct * valid).sum() / valid.sum().clamp(min=1)
        info = {"ce": loss.mean().item(), "token_acc": accuracy.item()}
        if "action.num_clipped" in batch:
            info["clipped"] = float(batch["action.num_clipped"])
        return loss, info

    # ---- inference -----------------------------------------------------------------------------

    def _argmax(self, logits: Tensor) -> Tensor:
        """(..., A, V) -> (..., A) tokens; discrete dims only choose among their classes."""
        return self._valid_only(logits).argmax(-1)

    def _valid_only(self, logits: Tensor) -> Tensor:
        """(..., A, V) logits with the tokens a dimension may not take (beyond a discrete dim's classes) at -inf."""
        return logits.masked_fill(~self.valid_tokens, float("-inf"))

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """Action tokens (B, 1, A) of the current step.

        With single frames (cameras (B, 3, H, W)) the policy's history is used and updated, as in
        ``select_action``. With a whole window (cameras (B, T, 3, H, W)) the result is computed from
        the window alone and the history is left untouched.
        """
        first_camera = batch[next(iter(self.config.image_features))] if self.config.image_features else None
        if first_camera is not None and first_camera.dim() == 5:
            if self.config.autoregressive:
                raise NotImplementedError(
                    "The autoregressive ablation decodes from its own past actions: use select_action step by step."
                )
            batch = self._pad_history(batch)
            frames = self.model.encode_frames(
                self._images(batch, time_axis=True), self._instruction(batch), self._state(batch, True)
            )
            return self._argmax(self.model.decode(frames, last_frame_only=True))
        return self._step(batch).unsqueeze(1)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """Single-frame observations for B environments -> action tokens (B, A) of this step."""
        return self._step(batch)

    def _step(self, batch: dict[str, Tensor]) -> Tensor:
        self._push_frame(batch)
        if not self.config.autoregressive:
            return self._argmax(self.model.decode(self._frame_tokens, last_frame_only=True)[:, -1])
        return self._decode_autoregressive()

    def _push_frame(self, batch: dict[str, Tensor]) -> None:
        """Encode the new frame of each environment into the history ring."""
        images, instruction, state = self._images(batch, False), self._instruction(batch), self._state(batch, False)
        self._check_finite([*images, instruction, state], [*self.config.image_features, "instruction", OBS_STATE])
        new = self.model.encode_frames(images, instruction, state)  # (B, 1, N, D)
        history = self.config.n_obs_steps
        if self._frame_tokens is None or self._frame_tokens.shape[0] != new.shape[0]:
            self._frame_tokens = new.expand(-1, history, -1, -1).contiguous()
            self._past_actions = None
        else:
            self._frame_tokens = torch.cat([self._frame_tokens[:, 1:], new], dim=1)

    @torch.no_grad()
    def step_logits(self, batch: dict[str, Tensor]) -> Tensor:
        """Like ``select_action`` (same history), but the current step's logits (B, A, V), discrete dims
        limited to their classes; argmax over V gives ``select_action``'s tokens. Not for the
        autoregressive ablation, whose logits depend on its own choices."""
        if self.config.autoregressive:
            raise NotImplementedError("step_logits: the autoregressive ablation decodes one dimension at a time.")
        self._push_frame(batch)
        return self._valid_only(self.model.decode(self._frame_tokens, last_frame_only=True)[:, -1])

    def _decode_autoregressive(self) -> Tensor:
        """The paper's ablation: one transformer pass per action dimension."""
        b = self._frame_tokens.shape[0]
        t, a = self.config.n_obs_steps, self.config.action_dim
        device = self._frame_tokens.device
        pad = torch.ones(b, t, dtype=torch.bool, device=device)
        actions = torch.zeros(b, t, a, dtype=torch.long, device=device)
        if self._past_actions is not None:
            actions[:, :-1] = self._past_actions[:, 1:]
            pad[:, :-1] = self._past_pad[:, 1:]
        pad[:, -1] = False
        for k in range(a):
            logits = self.model.decode(self._frame_tokens, actions, pad, last_frame_only=True)
            actions[:, -1, k] = self._argmax(logits[:, -1])[:, k]
        self._past_actions, self._past_pad = actions, pad
        return actions[:, -1]

    # ---- saving and loading --------------------------------------------------------------------

    def _card(self, dataset: dict | None, training: dict | None) -> str:
        return model_card(self.config, num_parameters=sum(p.numel() for p in self.parameters()), dataset=dataset,
                          training=training, repo_id=self.config.repo_id)

    def _save_pretrained(self, save_directory: Path, state_dict: dict[str, Tensor] | None = None) -> None:
        """LeRobot's files, plus the model card ``README.md``."""
        super()._save_pretrained(save_directory, state_dict=state_dict)
        step = checkpoint_step(save_directory)
        (Path(save_directory) / "README.md").write_text(self._card(self._dataset, {"steps": step} if step else None))

    def generate_model_card(self, dataset_repo_id: str, model_type: str, license: str | None, tags: list[str] | None,
                            cfg=None, dataset_meta=None):
        """The card ``push_model_to_hub`` uploads: this plugin's, with the training run's dataset and steps."""
        from huggingface_hub import ModelCard

        dataset = dataset_summary(dataset_meta) or self._dataset or {}
        dataset = {**dataset, "repo_id": dataset_repo_id}
        training = {"steps": cfg.steps, "batch_size": cfg.batch_size, "seed": cfg.seed} if cfg is not None else None
        return ModelCard(self._card(dataset, training))


    @classmethod
    def from_pretrained(cls, pretrained_name_or_path: str | Path, **kwargs) -> RT1Policy:
        """LeRobot's loader, but the backbone's ImageNet weights are never downloaded (the checkpoint
        holds every weight) and every key must match (``strict``), never a half-loaded policy."""
        kwargs["strict"] = True
        with _no_backbone_download():
            return super().from_pretrained(pretrained_name_or_path, **kwargs)

    @classmethod
    def _load_as_safetensor(cls, model: RT1Policy, model_file: str, map_location: str, strict: bool):
        if not os.path.isfile(model_file):
            raise FileNotFoundError(f"RT-1 weights file not found: {model_file}")
        _check_checkpoint_features(model.config, Path(model_file).parent / "config.json")
        try:
            state_dict = load_file(model_file, device="cpu")
        except (safetensors.SafetensorError, OSError, ValueError) as e:
            raise ValueError(f"Could not read RT-1 weights from {model_file}: {e}") from e
        expected = model.state_dict()
        missing = sorted(set(expected) - set(state_dict))
        unexpected = sorted(set(state_dict) - set(expected))
        wrong_shape = [
            f"{k}: file {tuple(state_dict[k].shape)} vs model {tuple(v.shape)}"
            for k, v in expected.items()
            if k in state_dict and state_dict[k].shape != v.shape
        ]
        if missing or unexpected or wrong_shape:
            raise ValueError(
                f"Weights in {model_file} do not match this RT-1 config: missing keys {missing[:5]}"
                f"{'...' if len(missing) > 5 else ''}, unexpected keys {unexpected[:5]}"
                f"{'...' if len(unexpected) > 5 else ''}, wrong shapes {wrong_shape[:5]}. Check that the "
                "checkpoint's config.json (cameras, action dim, history) matches the weights."
            )
        model.load_state_dict(state_dict, strict=True)
        logging.debug("Loaded %d RT-1 tensors from %s", len(state_dict), model_file)
        return model
