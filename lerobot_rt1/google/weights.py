"""Google's RT-1 variables (``agent/_actor_network/...`` of the official ``tf.train.Checkpoint``) as this
package's ``RT1Policy`` state dict: which official tensor fills which parameter, and how it is laid out.

``weight_map(model)`` lists, for every parameter and buffer of an ``RT1Model`` built like RT-1
(FiLM-EfficientNet-B3, TokenLearner, transformer), the official tensors it comes from and the layout
change; ``convert(read, model)`` applies it to tensors read by name (``checkpoint.TFCheckpoint.read``).

The official image tokenizer's Keras network numbers its layers with weights in creation order
(``_image_tokenizer/_tokenizer/net/layer_with_weights-K``): 0 is the input ``Normalization`` (its mean
and variance are preprocessing constants, not weights), 1-2 the stem conv and batch norm, then per
MBConv block its convs, batch norms and squeeze-excitation convs in torchvision's order, followed by
the block's FiLM layer, and last the top conv and batch norm: 235 layers for B3. Layouts: conv kernels
HWIO -> OIHW, depthwise (k, k, C, 1) -> (C, 1, k, k), dense (in, out) -> (out, in); the attention's
(D, H, Dh) query / key / value kernels become the rows of one (3 H Dh, D) ``qkv`` weight and the
(H, Dh, D) output kernel a (D, H Dh) weight; the one-hot position ``Dense`` (kernel + bias) becomes the
position table ``kernel + bias``.

Not used: ``_action_token_emb`` (RT-1 feeds zeros in the action slots) and ``layer_with_weights-0``
(read into the preprocessing constants by the converter).
"""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

NET = "agent/_actor_network/"
BACKBONE = NET + "_image_tokenizer/_tokenizer/net/layer_with_weights-"
UNUSED_PREFIXES = (NET + "_action_token_emb/", BACKBONE + "0/")


@dataclass(frozen=True)
class Mapping:
    """``key`` of the state dict <- the official tensors ``sources`` through ``transform`` (arrays -> array)."""

    key: str
    sources: tuple[str, ...]
    transform: Callable[..., np.ndarray]
    describe: str


def _same(x: np.ndarray) -> np.ndarray:
    return x


def _dense(x: np.ndarray) -> np.ndarray:
    return x.T


def _conv(x: np.ndarray) -> np.ndarray:
    return x.transpose(3, 2, 0, 1)


def _depthwise(x: np.ndarray) -> np.ndarray:
    return x.transpose(2, 3, 0, 1)


def _qkv_weight(q: np.ndarray, k: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.concatenate([w.reshape(w.shape[0], -1).T for w in (q, k, v)])


def _qkv_bias(q: np.ndarray, k: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.concatenate([b.reshape(-1) for b in (q, k, v)])


def _attention_out(x: np.ndarray) -> np.ndarray:
    return x.reshape(-1, x.shape[-1]).T


def _positions(kernel: np.ndarray, bias: np.ndarray) -> np.ndarray:
    return kernel + bias


def _batch_norm(key: str, official: str) -> list[Mapping]:
    names = {"weight": "gamma", "bias": "beta", "running_mean": "moving_mean", "running_var": "moving_variance"}
    return [Mapping(f"{key}.{ours}", (f"{official}/{theirs}",), _same, "as is") for ours, theirs in names.items()]


def _film(key: str, official: str) -> list[Mapping]:
    maps = []
    for part in ("add", "mult"):
        source = f"{official}/_projection_{part}/"
        maps += [Mapping(f"{key}.{part}.weight", (source + "kernel",), _dense, "transposed"),
                 Mapping(f"{key}.{part}.bias", (source + "bias",), _same, "as is")]
    return maps


def _layer(key: str, module: nn.Module, official: str) -> list[Mapping]:
    if isinstance(module, nn.BatchNorm2d):
        return _batch_norm(key, official)
    if isinstance(module, nn.Conv2d):
        if module.groups > 1:
            mapped = [Mapping(f"{key}.weight", (f"{official}/depthwise_kernel",), _depthwise, "(k,k,C,1) -> (C,1,k,k)")]
        else:
            mapped = [Mapping(f"{key}.weight", (f"{official}/kernel",), _conv, "HWIO -> OIHW")]
        if module.bias is not None:
            mapped.append(Mapping(f"{key}.bias", (f"{official}/bias",), _same, "as is"))
        return mapped
    return _film(key, official)


def _backbone_layers(vision: nn.Module, prefix: str) -> list[tuple[str, nn.Module]]:
    """The encoder's layers with weights in the official network's order (see the module docstring)."""
    def convs_and_norms(module: nn.Module, name: str) -> list[tuple[str, nn.Module]]:
        return [(f"{name}.{n}", m) for n, m in module.named_modules() if isinstance(m, (nn.Conv2d, nn.BatchNorm2d))]

    layers = convs_and_norms(vision.stem, prefix + "stem")
    for i, (block, film) in enumerate(zip(vision.blocks, vision.films, strict=True)):
        layers += convs_and_norms(block, f"{prefix}blocks.{i}")
        layers.append((f"{prefix}films.{i}", film))
    return layers + convs_and_norms(vision.top, prefix + "top")


def weight_map(model: nn.Module, prefix: str = "model.") -> list[Mapping]:
    """Every parameter and batch-norm statistic of ``model`` (an ``RT1Model``; ``prefix``: its name in the
    policy's state dict) with the official tensors it is made from."""
    tokenizer, transformer = NET + "_image_tokenizer/", NET + "_transformer/"
    maps: list[Mapping] = []
    for k, (key, module) in enumerate(_backbone_layers(model.vision, prefix + "vision."), start=1):
        maps += _layer(key, module, f"{BACKBONE}{k}")
    maps.append(Mapping(f"{prefix}vision.proj.weight", (tokenizer + "_tokenizer/conv1x1/kernel",), _conv,
                        "HWIO -> OIHW"))
    maps += _film(f"{prefix}vision.proj_film", tokenizer + "_tokenizer/film_layer")
    learner = tokenizer + "_token_learner/"
    maps += [Mapping(f"{prefix}token_learner.norm.weight", (learner + "layernorm/gamma",), _same, "as is"),
             Mapping(f"{prefix}token_learner.norm.bias", (learner + "layernorm/beta",), _same, "as is")]
    for i, layer in ((0, "_hidden_layer"), (2, "_output_layer")):
        mlp = f"{prefix}token_learner.mlp.{i}."
        maps += [Mapping(mlp + "weight", (f"{learner}mlp/{layer}/kernel",), _dense, "transposed"),
                 Mapping(mlp + "bias", (f"{learner}mlp/{layer}/bias",), _same, "as is")]
    t = f"{prefix}transformer."
    maps += [Mapping(t + "token_proj.weight", (transformer + "_token_emb/kernel",), _dense, "transposed"),
             Mapping(t + "token_proj.bias", (transformer + "_token_emb/bias",), _same, "as is"),
             Mapping(t + "position.weight", (transformer + "_position_emb/kernel", transformer + "_position_emb/bias"),
                     _positions, "kernel + bias (a one-hot Dense)")]
    for i in range(len(model.transformer.blocks)):
        layer, block = f"{transformer}_layers/{i}/", f"{t}blocks.{i}."
        dense = [f"{layer}mha1/_{part}_dense" for part in ("query", "key", "value")]
        maps += [Mapping(block + "norm1.weight", (layer + "layernorm1/gamma",), _same, "as is"),
                 Mapping(block + "norm1.bias", (layer + "layernorm1/beta",), _same, "as is"),
                 Mapping(block + "attn.qkv.weight", tuple(d + "/kernel" for d in dense), _qkv_weight,
                         "(D,H,Dh) x3 -> rows of (3HDh, D)"),
                 Mapping(block + "attn.qkv.bias", tuple(d + "/bias" for d in dense), _qkv_bias, "(H,Dh) x3 -> (3HDh,)"),
                 Mapping(block + "attn.out.weight", (layer + "mha1/_output_dense/kernel",), _attention_out,
                         "(H,Dh,D) -> (D, HDh)"),
                 Mapping(block + "attn.out.bias", (layer + "mha1/_output_dense/bias",), _same, "as is"),
                 Mapping(block + "norm2.weight", (layer + "layernorm2/gamma",), _same, "as is"),
                 Mapping(block + "norm2.bias", (layer + "layernorm2/beta",), _same, "as is")]
        ff = block + "ff."
        if model.transformer.blocks[i].ff.kind != "linear":
            raise ValueError("the official RT-1 transformer has a one-Dense feed-forward (feed_forward='linear')")
        maps += [Mapping(ff + "fc.weight", (layer + "ff/kernel",), _dense, "transposed"),
                 Mapping(ff + "fc.bias", (layer + "ff/bias",), _same, "as is")]
    maps += [Mapping(t + "head.weight", (transformer + "_output_tokens/kernel",), _dense, "transposed"),
             Mapping(t + "head.bias", (transformer + "_output_tokens/bias",), _same, "as is")]
    return maps


def check_shapes(maps: list[Mapping], shapes: dict[str, tuple[int, ...]], state: dict[str, torch.Tensor]) -> None:
    """Raise one line naming the first official tensor that is missing or whose converted shape is not the
    parameter's (``shapes``: official name -> shape, e.g. from ``read_index``), and any official network
    tensor that nothing uses."""
    used: set[str] = set()
    for m in maps:
        missing = [s for s in m.sources if s not in shapes]
        if missing:
            raise ValueError(f"the checkpoint has no {missing[0]} (for {m.key})")
        got = m.transform(*(np.zeros(shapes[s], dtype=np.float32) for s in m.sources)).shape
        if tuple(got) != tuple(state[m.key].shape):
            official = ", ".join(f"{s} {tuple(shapes[s])}" for s in m.sources)
            raise ValueError(f"{official} gives {m.key} the shape {tuple(got)}; this RT-1 has "
                             f"{tuple(state[m.key].shape)}")
        used.update(m.sources)
    left = sorted(n for n in shapes if n.startswith(NET) and n not in used and not n.startswith(UNUSED_PREFIXES))
    if left:
        raise ValueError(f"{len(left)} official tensors have no place in this RT-1, e.g. {left[0]} {shapes[left[0]]}")


def convert(read: Callable[[str], np.ndarray], model: nn.Module, prefix: str = "model.") -> dict[str, torch.Tensor]:
    """The state-dict entries of ``model`` (parameters and batch-norm statistics) from the official tensors
    ``read(name)`` returns, shapes checked; ``num_batches_tracked`` and non-learned buffers are left out."""
    state = {f"{prefix}{k}": v for k, v in model.state_dict().items()}
    out = {}
    for m in weight_map(model, prefix):
        value = torch.from_numpy(np.ascontiguousarray(m.transform(*(read(s) for s in m.sources)), dtype=np.float32))
        if value.shape != state[m.key].shape:
            raise ValueError(f"{', '.join(m.sources)} gives {m.key} the shape {tuple(value.shape)}; this RT-1 has "
                             f"{tuple(state[m.key].shape)}")
        out[m.key] = value
    return out
