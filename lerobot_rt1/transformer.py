"""RT-1's decoder-only transformer and its attention mask (``transformer.py`` of the official code).

Shapes: B batch, L sequence length (T frames x (N image tokens + A action slots)), D model width.
"""

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from lerobot_rt1.configuration_rt1 import FEED_FORWARD_TYPES


class Linear(nn.Linear):
    """``nn.Linear`` that can also compute a slice of its outputs: the last block computes the queries of the
    readout positions only, from the first rows of the fused q/k/v weight."""

    def forward(self, x: Tensor) -> Tensor:
        """(..., in_features) -> (..., out_features)."""
        return self.project(x)

    def project(self, x: Tensor, rows: slice = slice(None)) -> Tensor:
        """x (..., in_features) through the output rows ``rows`` of the layer: (..., len(rows))."""
        return F.linear(x, self.weight[rows], None if self.bias is None else self.bias[rows])


def rt1_attention_mask(num_frames: int, tokens_per_frame: int, action_dim: int, autoregressive: bool) -> Tensor:
    """(L, L) bool, True where query row i may attend to key column j.

    Layout: frame t holds ``tokens_per_frame`` image tokens followed by ``action_dim`` action slots.
    Image tokens are causal over the whole sequence. In the default (non-autoregressive) RT-1 an
    action slot attends only to image tokens of its own and earlier frames: never to an action slot,
    itself included (``transformer_network.py``, causal mask minus the action mask). With
    ``autoregressive=True`` (the paper's ablation) the mask is plainly causal.
    """
    step = tokens_per_frame + action_dim
    length = num_frames * step
    mask = torch.ones(length, length, dtype=torch.bool).tril()
    if autoregressive:
        return mask
    is_action = (torch.arange(length) % step) >= tokens_per_frame
    mask[is_action[:, None] & is_action[None, :]] = False
    return mask


class SelfAttention(nn.Module):
    """Multi-head self-attention with Keras' layout: q/k/v project D -> H*Dh, the output H*Dh -> D."""

    def __init__(self, dim: int, num_heads: int, head_dim: int, dropout: float):
        super().__init__()
        self.num_heads, self.head_dim, self.dropout = num_heads, head_dim, dropout
        self.qkv = Linear(dim, 3 * num_heads * head_dim)
        self.out = Linear(num_heads * head_dim, dim)

    def forward(self, x: Tensor, mask: Tensor, rows: Tensor | None = None) -> Tensor:
        """x: (B, L, D), mask: (L, L) bool -> (B, L, D); with ``rows`` (R,) only those queries -> (B, R, D)."""
        b, length, _ = x.shape
        heads, width = self.num_heads, self.num_heads * self.head_dim
        if rows is None:
            q, k, v = self.qkv(x).view(b, length, 3, heads, self.head_dim).permute(2, 0, 3, 1, 4)
        else:
            q = self.qkv.project(x[:, rows], slice(0, width)).view(b, -1, heads, self.head_dim).transpose(1, 2)
            kv = self.qkv.project(x, slice(width, None))
            k, v = kv.view(b, length, 2, heads, self.head_dim).permute(2, 0, 3, 1, 4)
            mask = mask[rows]
        y = F.scaled_dot_product_attention(
            q, k, v, attn_mask=mask, dropout_p=self.dropout if self.training else 0.0
        )
        return self.out(y.transpose(1, 2).reshape(b, -1, width))


class FeedForward(nn.Module):
    """``"linear"``: one Linear(D, D) without activation, RT-1's legacy block (the official code's
    ``Dense(feed_forward_size)``; the JAX port calls it ``FFNOptions.LINEAR``). ``"gelu"``:
    Linear -> GELU -> Linear. ``"swiglu"``: the gated variant used by RT-1-X."""

    def __init__(self, dim: int, hidden_dim: int, kind: str):
        super().__init__()
        if kind not in FEED_FORWARD_TYPES:
            raise ValueError(f"Unknown feed_forward {kind!r}; expected one of {FEED_FORWARD_TYPES}.")
        self.kind = kind
        if kind == "linear":
            self.fc = Linear(dim, dim)
        elif kind == "gelu":
            self.fc = Linear(dim, hidden_dim)
            self.proj = Linear(hidden_dim, dim)
        else:
            self.fc = Linear(dim, 2 * hidden_dim)
            self.proj = Linear(hidden_dim, dim)

    def forward(self, x: Tensor) -> Tensor:
        if self.kind == "linear":
            return self.fc(x)
        if self.kind == "gelu":
            return self.proj(F.gelu(self.fc(x)))
        value, gate = self.fc(x).chunk(2, dim=-1)
        return self.proj(value * F.silu(gate))


class Block(nn.Module):
    """Pre-LN block: x + Attn(LN(x)), then x + Dropout(FFN(LN(x)))."""

    def __init__(self, dim: int, num_heads: int, head_dim: int, ff_dim: int, ff_kind: str, dropout: float):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.attn = SelfAttention(dim, num_heads, head_dim, dropout)
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.ff = FeedForward(dim, ff_dim, ff_kind)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: Tensor, mask: Tensor, rows: Tensor | None = None) -> Tensor:
        """(B, L, D) -> (B, L, D), or (B, R, D) for the query ``rows`` only."""
        attended = self.attn(self.norm1(x), mask, rows)
        x = (x if rows is None else x[:, rows]) + attended
        return x + self.dropout(self.ff(self.norm2(x)))


class Transformer(nn.Module):
    """Tokens (B, L, E) -> logits (B, L, vocab_size).

    Every input token goes through one Linear(E, D) (E = ``token_dim``, D unless given) and gets a
    learned absolute position embedding
    (the official ``Dense`` of a one-hot position, i.e. a table of ``max_len`` rows); no final
    LayerNorm before the output head, as in the official code.
    """

    def __init__(
        self,
        dim: int = 512,
        num_layers: int = 8,
        num_heads: int = 8,
        head_dim: int = 128,
        ff_dim: int = 512,
        ff_kind: str = "linear",
        dropout: float = 0.1,
        vocab_size: int = 256,
        max_len: int = 114,
        token_dim: int | None = None,
    ):
        super().__init__()
        self.token_proj = Linear(token_dim or dim, dim)
        self.position = nn.Embedding(max_len, dim)
        self.blocks = nn.ModuleList(
            Block(dim, num_heads, head_dim, ff_dim, ff_kind, dropout) for _ in range(num_layers)
        )
        self.head = Linear(dim, vocab_size)

    def forward(self, tokens: Tensor, mask: Tensor, readout: Tensor | None = None) -> Tensor:
        """tokens: (B, L, E), L <= max_len; mask: (L, L) bool -> logits (B, L, vocab_size).

        With ``readout`` (R,) positions, logits (B, R, vocab_size) of those positions only: the last
        block then computes just those queries (its other outputs would be thrown away).
        """
        x = self.token_proj(tokens) + self.position.weight[: tokens.shape[1]]
        for block in self.blocks[:-1]:
            x = block(x, mask)
        return self.head(self.blocks[-1](x, mask, readout))
