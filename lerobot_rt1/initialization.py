"""The official code's initialisers for a new policy (``RT1Config.initialization="rt1_official"``).

google-research/robotics_transformer names an initialiser in three places (FiLM's zero projections and
TokenLearner's glorot-uniform MLP are set in their modules, ``film.py`` and ``token_learner.py``, under
either setting; the encoder's 1x1 projection is ``VarianceScaling()``); every other layer takes Keras'
defaults: ``Dense`` and ``MultiHeadAttention`` a glorot-uniform kernel and zero bias. Keras computes a
kernel's fans from its own shape, so an attention projection's kernel (D, H, Dh) counts as a 1-d
convolution: fan_in = D x H, fan_out = D x Dh (``keras_fans``), bounds much tighter than a (D, H Dh)
matrix's. PyTorch's defaults differ in all of them: ``nn.Linear``'s bound is 1 / sqrt(fan_in) for weights
and biases, and ``nn.Embedding`` draws positions from N(0, 1), ~17x the official spread
(``initialization="pytorch"`` keeps them).
"""

import math

import torch
from torch import nn


def keras_fans(shape: tuple[int, ...]) -> tuple[int, int]:
    """(fan_in, fan_out) as Keras computes them for a kernel of ``shape``: (in, out) for a matrix; for more
    dims, the leading dims are a receptive field multiplying the last two."""
    if len(shape) == 1:
        return shape[0], shape[0]
    receptive = math.prod(shape[:-2])
    return shape[-2] * receptive, shape[-1] * receptive


@torch.no_grad()
def glorot_uniform_(weight: torch.Tensor, keras_shape: tuple[int, ...]) -> None:
    """Fill ``weight`` from U(-b, b), b = sqrt(6 / (fan_in + fan_out)) of the Keras kernel ``keras_shape``."""
    fan_in, fan_out = keras_fans(keras_shape)
    bound = math.sqrt(6.0 / (fan_in + fan_out))
    weight.uniform_(-bound, bound)


@torch.no_grad()
def variance_scaling_(weight: torch.Tensor, fan_in: int) -> None:
    """Keras' ``VarianceScaling()``: a normal truncated at two standard deviations, std sqrt(1 / fan_in) after
    the truncation."""
    std = math.sqrt(1.0 / fan_in) / 0.87962566103423978  # the std of N(0, 1) truncated to [-2, 2]
    nn.init.trunc_normal_(weight, std=std, a=-2 * std, b=2 * std)


def _dense(layer: nn.Linear) -> None:
    """A Keras ``Dense``: glorot-uniform kernel (in, out), zero bias."""
    glorot_uniform_(layer.weight, (layer.in_features, layer.out_features))
    if layer.bias is not None:
        nn.init.zeros_(layer.bias)


def init_transformer(transformer: nn.Module) -> None:
    """The official transformer's initialisation: every Dense (token and position embeddings, feed-forward,
    output head) and the attention projections as Keras' defaults make them."""
    _dense(transformer.token_proj)
    glorot_uniform_(transformer.position.weight, tuple(transformer.position.weight.shape))  # Dense(one-hot)
    _dense(transformer.head)
    for block in transformer.blocks:
        attn = block.attn
        dim, heads, head_dim = attn.qkv.in_features, attn.num_heads, attn.head_dim
        for part in attn.qkv.weight.view(3, heads * head_dim, dim):  # query, key, value (D, H, Dh) kernels
            glorot_uniform_(part, (dim, heads, head_dim))
        nn.init.zeros_(attn.qkv.bias)
        glorot_uniform_(attn.out.weight, (heads, head_dim, dim))
        nn.init.zeros_(attn.out.bias)
        for layer in block.ff.modules():
            if isinstance(layer, nn.Linear):
                _dense(layer)


def init_rt1(model: nn.Module) -> None:
    """A new ``RT1``'s official initialisation (the backbone keeps torchvision's, or ImageNet's, weights)."""
    variance_scaling_(model.vision.proj.weight, model.vision.proj.in_channels)
    init_transformer(model.transformer)
    if hasattr(model, "state_proj"):
        _dense(model.state_proj)
    if hasattr(model, "action_embedding"):  # the ablation's: the official Dense of a one-hot token
        glorot_uniform_(model.action_embedding.weight, tuple(model.action_embedding.weight.shape))


__all__ = ["glorot_uniform_", "init_rt1", "init_transformer", "keras_fans", "variance_scaling_"]
