"""RT-1's history of frames: the closed-loop ring of per-frame tokens, and front-padding of short windows.

Shapes: B environments, T = ``n_obs_steps`` frames, N tokens per frame, D token width, A action dims,
S = ``history_stride`` (control ticks from one history frame to the next).
"""

import torch
from torch import Tensor


class FrameHistory:
    """The tokens of each of B environments' recent frames, so that each step encodes only its new frame.

    With ``stride`` S it keeps the last (T - 1) * S + 1 frames and hands out every S-th, ending at the
    newest: the window ``-(T-1)*S, ..., -S, 0`` that training samples (``observation_delta_indices``).
    An episode's first frame fills the whole history, as LeRobot's dataset pads the start of an episode
    (it clamps indices before the episode to its first frame); with ``grow=True`` the window instead holds
    only the frames seen so far (1, 2, ... up to T: the official network's start from its zero state, where
    no token attends to a frame slot not yet written). A batch of another size starts a new history.
    The autoregressive ablation also keeps its past action tokens and which of them are padding.
    """

    def __init__(self, length: int, stride: int = 1, grow: bool = False):
        self.length, self.stride, self.grow = length, stride, grow
        self.clear()

    def clear(self) -> None:
        self.frames: Tensor | None = None  # (B, (T-1)*S + 1, N, D), oldest first
        self.actions: Tensor | None = None  # (B, T, A), autoregressive ablation only
        self.actions_pad: Tensor | None = None  # (B, T)

    @property
    def tokens(self) -> Tensor | None:
        """The window (B, T, N, D): every S-th kept frame, ending at the newest (with ``grow``, T grows from 1)."""
        if self.frames is None:
            return None
        return self.frames[:, (self.frames.shape[1] - 1) % self.stride :: self.stride]

    def push(self, frame_tokens: Tensor) -> Tensor:
        """Add each environment's new frame (B, 1, N, D); returns the window (B, T, N, D)."""
        kept = (self.length - 1) * self.stride + 1
        if self.frames is None or self.frames.shape[0] != frame_tokens.shape[0]:
            self.frames = frame_tokens if self.grow else frame_tokens.expand(-1, kept, -1, -1).contiguous()
            self.actions = self.actions_pad = None
        else:
            self.frames = torch.cat([self.frames[:, 1 if self.frames.shape[1] == kept else 0 :], frame_tokens], dim=1)
        return self.tokens

    def action_window(self, action_dim: int) -> tuple[Tensor, Tensor]:
        """Past action tokens shifted one step (B, T, A), the current step's zero, and their padding (B, T)."""
        b, device = self.tokens.shape[0], self.tokens.device
        actions = torch.zeros(b, self.length, action_dim, dtype=torch.long, device=device)
        pad = torch.ones(b, self.length, dtype=torch.bool, device=device)
        if self.actions is not None:
            actions[:, :-1], pad[:, :-1] = self.actions[:, 1:], self.actions_pad[:, 1:]
        pad[:, -1] = False
        return actions, pad


def pad_window(batch: dict[str, Tensor], keys: list[str], length: int, pad_key: str) -> dict[str, Tensor]:
    """A batch whose windows (B, t, ...) of ``keys`` are shorter than ``length`` frames, front-padded by
    repeating the first frame and flagged in ``pad_key`` (B, length), as LeRobot's dataset pads them."""
    present = [k for k in keys if k in batch]
    b, t = batch[present[0]].shape[:2]
    if t == length:
        return batch
    if t > length:
        raise ValueError(f"Got a window of {t} frames; this policy was built for n_obs_steps={length}.")
    device = batch[present[0]].device
    index = torch.clamp(torch.arange(length, device=device) - (length - t), min=0)
    padded = {**batch, **{k: batch[k].index_select(1, index) for k in present}}
    pad = batch.get(pad_key)
    pad = torch.zeros(b, t, dtype=torch.bool, device=device) if pad is None else pad.bool()
    padded[pad_key] = torch.cat([torch.ones(b, length - t, dtype=torch.bool, device=device), pad], dim=1)
    return padded
