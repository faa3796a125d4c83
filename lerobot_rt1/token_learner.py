"""TokenLearner (Ryoo et al. 2021) as used by RT-1: 81 spatial tokens -> 8 learned tokens per image."""

from torch import Tensor, nn


class TokenLearner(nn.Module):
    """Soft spatial attention that pools ``N`` input tokens into ``num_tokens`` output tokens.

    LayerNorm -> Linear(D, hidden) -> GELU (tanh) -> Linear(hidden, num_tokens) gives one weight
    per (position, output token); a softmax over positions turns each column into a distribution,
    and each output token is the weighted sum of the *un-normalised* input tokens
    (``tokenizers/token_learner.py`` of the official code).

    Args:
        dim: D, the token width (512).
        num_tokens: S, output tokens per image (RT-1: 8).
        hidden_dim: width of the MLP (RT-1: 64).
    """

    def __init__(self, dim: int, num_tokens: int = 8, hidden_dim: int = 64):
        super().__init__()
        self.norm = nn.LayerNorm(dim, eps=1e-6)
        self.mlp = nn.Sequential(
            nn.Linear(dim, hidden_dim), nn.GELU(approximate="tanh"), nn.Linear(hidden_dim, num_tokens)
        )
        for layer in (self.mlp[0], self.mlp[2]):
            nn.init.xavier_uniform_(layer.weight)
            nn.init.normal_(layer.bias, std=1e-6)

    def attention(self, x: Tensor) -> Tensor:
        """x: (B, N, D) -> (B, N, S): for each output token, a distribution over the N positions."""
        return self.mlp(self.norm(x)).softmax(dim=1)

    def forward(self, x: Tensor) -> Tensor:
        """x: (B, N, D) -> (B, S, D)."""
        return self.attention(x).transpose(1, 2) @ x
