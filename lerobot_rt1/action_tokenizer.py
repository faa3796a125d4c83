"""RT-1 action tokenizer: one discrete token per action dimension.

Continuous dimensions arrive normalized to [-1, 1] (LeRobot's MIN_MAX or QUANTILES normalizer runs
first) and are cut into ``num_bins`` bins. Discrete dimensions (a gripper open/close flag, RT-1's
terminate/mode token) carry a class index ``0 .. n_classes - 1`` and map to that token directly.

Two binning rules are offered:

- ``"uniform"`` (default, the paper's wording: "256 bins, uniformly distributed within the bounds"):
  ``num_bins`` equal-width bins on [-1, 1]; a token decodes to its bin centre, so the round-trip
  error is at most half a bin (1/256 of the range for 256 bins).
- ``"rt1_official"`` (``tokenizers/action_tokenizer.py`` of the official code): clip, map to [0, 1],
  multiply by ``num_bins - 1`` and truncate; a token decodes to ``token / (num_bins - 1)``, i.e. the
  bin's lower edge (exactly +1 for the last token). Round-trip error up to one bin.
"""

import torch
from torch import Tensor

from lerobot_rt1.configuration_rt1 import BINNING_RULES, DISCRETE_DECODINGS


class ActionTokenizer:
    """Maps normalized actions ``(..., A)`` to tokens ``(..., A)`` (int64) and back.

    Args:
        action_dim: A, the number of action dimensions (one token each).
        num_bins: vocabulary size per dimension (RT-1: 256).
        discrete_dims: ``{dim index: number of classes}`` for dimensions that hold a class index.
        binning: ``"uniform"`` or ``"rt1_official"`` (see the module docstring).
        discrete_decoding: ``"classes"``: a discrete dim's token must be one of its classes (a token beyond
            them is an error); ``"rt1_official"``: a token beyond the classes decodes to class 0, as the
            official detokenizer reads ``terminate_episode``.
    """

    def __init__(
        self,
        action_dim: int,
        num_bins: int = 256,
        discrete_dims: dict[int, int] | None = None,
        binning: str = "uniform",
        discrete_decoding: str = "classes",
    ):
        if binning not in BINNING_RULES:
            raise ValueError(f"Unknown action binning rule {binning!r}; expected one of {BINNING_RULES}.")
        if discrete_decoding not in DISCRETE_DECODINGS:
            raise ValueError(f"Unknown discrete decoding {discrete_decoding!r}; expected one of {DISCRETE_DECODINGS}.")
        discrete_dims = dict(discrete_dims or {})
        for dim, n_classes in discrete_dims.items():
            if not 0 <= dim < action_dim:
                raise ValueError(f"Discrete action dim {dim} is outside the action's {action_dim} dims.")
            if not 2 <= n_classes <= num_bins:
                raise ValueError(
                    f"Discrete action dim {dim} has {n_classes} classes; expected 2..{num_bins} (num_bins)."
                )
        self.action_dim = action_dim
        self.num_bins = num_bins
        self.binning = binning
        self.discrete_decoding = discrete_decoding
        self.discrete_dims = discrete_dims
        is_discrete = torch.zeros(action_dim, dtype=torch.bool)
        is_discrete[list(discrete_dims)] = True
        self._is_discrete = is_discrete

    def _check_shape(self, x: Tensor) -> None:
        if x.shape[-1] != self.action_dim:
            raise ValueError(
                f"Expected actions with {self.action_dim} dims in the last axis, got shape {tuple(x.shape)}."
            )

    def count_out_of_range(self, action: Tensor) -> int:
        """Number of continuous entries outside [-1, 1] (they are clipped into the end bins)."""
        continuous = action[..., ~self._is_discrete.to(action.device)]
        return int((continuous.abs() > 1).sum())

    def tokenize(self, action: Tensor) -> Tensor:
        """(..., A) float, continuous dims in [-1, 1] (clipped if outside) -> (..., A) int64 tokens."""
        self._check_shape(action)
        unit = (action.double().clamp(-1.0, 1.0) + 1.0) / 2.0
        if self.binning == "uniform":
            tokens = torch.floor(unit * self.num_bins).clamp_(max=self.num_bins - 1)
        else:
            # Decoded tokens sit exactly on bin edges; 2e-5 of a bin absorbs their float32 rounding.
            tokens = torch.floor(unit * (self.num_bins - 1) + 2e-5)
        tokens = tokens.long()
        for dim, n_classes in self.discrete_dims.items():
            tokens[..., dim] = self._class_index(action[..., dim], dim, n_classes)
        return tokens

    def _class_index(self, values: Tensor, dim: int, n_classes: int) -> Tensor:
        rounded = torch.round(values.float())
        bad = ((rounded - values.float()).abs() > 1e-3) | (rounded < 0) | (rounded >= n_classes)
        if bool(bad.any()):
            example = values[bad].flatten()[0].item()
            raise ValueError(
                f"Discrete action dim {dim} must hold a class index in 0..{n_classes - 1}, got {example}. "
                "Discrete dims bypass normalization (make_rt1_pre_post_processors gives them identity "
                "stats); check the dataset's action values and `discrete_action_dims`."
            )
        return rounded.long()

    def detokenize(self, tokens: Tensor) -> Tensor:
        """(..., A) integer tokens -> (..., A) float32: normalized values, class indices for discrete dims."""
        self._check_shape(tokens)
        t = tokens.float()
        if self.binning == "uniform":
            values = (t + 0.5) / self.num_bins * 2.0 - 1.0
        else:
            values = t / (self.num_bins - 1) * 2.0 - 1.0
        for dim, n_classes in self.discrete_dims.items():
            beyond = tokens[..., dim] >= n_classes
            if not bool(beyond.any()):
                continue
            if self.discrete_decoding == "classes":
                raise ValueError(f"Discrete action dim {dim} got token {int(tokens[..., dim][beyond].flatten()[0])}; "
                                 f"its classes are 0..{n_classes - 1}.")
            t[..., dim] = t[..., dim].masked_fill(beyond, 0.0)
        is_discrete = self._is_discrete.to(tokens.device)
        return torch.where(is_discrete, t, values)

    def valid_logits_mask(self, device: torch.device | None = None) -> Tensor:
        """(A, num_bins) bool: which tokens are valid outputs per dim (discrete dims: their classes only)."""
        mask = torch.ones(self.action_dim, self.num_bins, dtype=torch.bool, device=device)
        for dim, n_classes in self.discrete_dims.items():
            mask[dim, n_classes:] = False
        return mask
