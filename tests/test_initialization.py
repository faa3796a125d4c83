"""A new policy starts as the official code's Keras layers do (``initialization="rt1_official"``), PyTorch's
module defaults as the documented alternative."""

import math

import pytest
import torch
from helpers import tiny_config

from lerobot_rt1.initialization import keras_fans
from lerobot_rt1.modeling_rt1 import RT1Policy


def _uniform_bound(fan_in: int, fan_out: int) -> float:
    return math.sqrt(6 / (fan_in + fan_out))


def test_keras_fans_of_the_official_kernels():
    assert keras_fans((114, 512)) == (114, 512)  # position Dense over one-hot positions
    assert keras_fans((512, 8, 128)) == (4096, 65536)  # an attention query / key / value kernel
    assert keras_fans((8, 128, 512)) == (1024, 4096)  # the attention output kernel


def test_a_new_policy_starts_from_the_official_initialisers():
    torch.manual_seed(0)
    config = tiny_config(n_obs_steps=6, num_layers=2, dim_model=128, num_heads=4, head_dim=64)
    model = RT1Policy(config).model.requires_grad_(False)
    transformer = model.transformer
    rows, dim = transformer.position.weight.shape
    position = transformer.position.weight
    bound = _uniform_bound(rows, dim)  # glorot-uniform over (max_len, D), not N(0, 1)
    assert position.abs().max() <= bound and position.std() == pytest.approx(bound / math.sqrt(3), rel=0.05)

    attn = transformer.blocks[0].attn
    q = attn.qkv.weight[: 4 * 64]
    bound = _uniform_bound(128 * 4, 128 * 64)
    assert q.abs().max() <= bound and q.std() == pytest.approx(bound / math.sqrt(3), rel=0.05)
    bound = _uniform_bound(64 * 4, 128 * 4)
    assert attn.out.weight.abs().max() <= bound
    assert attn.qkv.bias.abs().max() == 0 and attn.out.bias.abs().max() == 0
    head = transformer.head
    assert head.weight.std() == pytest.approx(_uniform_bound(128, 256) / math.sqrt(3), rel=0.05)
    assert head.bias.abs().max() == 0 and transformer.token_proj.bias.abs().max() == 0
    proj = model.vision.proj.weight  # VarianceScaling(): truncated normal, std sqrt(1 / fan_in)
    assert proj.std() == pytest.approx(math.sqrt(1 / model.vision.proj.in_channels), rel=0.05)
    assert proj.abs().max() <= 2.3 * math.sqrt(1 / model.vision.proj.in_channels)


def test_pytorch_initialisation_is_the_option():
    torch.manual_seed(0)
    transformer = RT1Policy(tiny_config(initialization="pytorch")).model.transformer.requires_grad_(False)
    assert transformer.position.weight.std() == pytest.approx(1.0, rel=0.1)  # nn.Embedding's N(0, 1)
    assert transformer.head.bias.abs().max() > 0  # nn.Linear's uniform bias
    with pytest.raises(ValueError, match="initialization"):
        tiny_config(initialization="glorot")
