import torch

from lerobot_rt1.token_learner import TokenLearner


def test_token_learner_pools_81_to_8_convex_combinations():
    tl = TokenLearner(32, num_tokens=8, hidden_dim=64)
    x = torch.randn(3, 81, 32)
    out = tl(x)
    assert out.shape == (3, 8, 32)
    # Each output token is a softmax-weighted sum of the (un-normalised) inputs.
    weights = tl.mlp(tl.norm(x)).softmax(dim=1)
    torch.testing.assert_close(out, weights.transpose(1, 2) @ x)
    assert torch.allclose(weights.sum(1), torch.ones(3, 8))
    # Constant inputs pass through unchanged.
    const = torch.ones(1, 81, 32) * 3.0
    torch.testing.assert_close(tl(const), torch.ones(1, 8, 32) * 3.0)
