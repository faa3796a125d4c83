"""The official RT-1 variables -> this package's state dict (``lerobot_rt1.google.weights``), on the real key
layouts of the released checkpoints, and the layout changes on values."""

from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_rt1 import RT1Config, RT1Policy
from lerobot_rt1.google.checkpoint import read_index
from lerobot_rt1.google.weights import NET, UNUSED_PREFIXES, check_shapes, convert, weight_map

INDEXES = Path(__file__).parent / "fixtures/rt1_tf_index"


def rt1(**overrides) -> RT1Policy:
    config = RT1Config(pretrained_backbone_weights=None, device="cpu", **overrides)
    config.input_features = {"observation.images.image": PolicyFeature(FeatureType.VISUAL, (3, 256, 320))}
    config.output_features = {"action": PolicyFeature(FeatureType.ACTION, (11,))}
    return RT1Policy(config)


@pytest.fixture(scope="module")
def policy():
    return rt1()


@pytest.mark.parametrize("name", ["rt1main", "rt1simreal"])
def test_every_official_tensor_has_one_place(policy, name):
    shapes = {k: e.shape for k, e in read_index(INDEXES / f"{name}.index").items()}
    maps = weight_map(policy.model)
    state = policy.state_dict()
    check_shapes(maps, shapes, state)
    keys = [m.key for m in maps]
    assert len(keys) == len(set(keys))
    assert set(keys) == {k for k in state if not k.endswith("num_batches_tracked")}
    used = {s for m in maps for s in m.sources}
    unused = {n for n in shapes if n.startswith(NET)} - used
    assert unused and all(n.startswith(UNUSED_PREFIXES) for n in unused)
    assert len(used) + len(unused) == 732


def test_rt1multirobot_converts_with_its_wider_transformer():
    """rt1multirobot: 10 layers of width 1024 over 512-d image tokens. The converter reads its sizes from the
    index (``image_token_dim`` 512 under ``dim_model`` 1024) and every network tensor finds its place."""
    from lerobot_rt1.google.convert import official_config

    shapes = {k: e.shape for k, e in read_index(INDEXES / "rt1multirobot.index").items()}
    config = official_config(shapes, (np.zeros(3), np.ones(3)))
    assert (config.dim_model, config.image_token_dim, config.num_layers, config.num_heads, config.head_dim) == (
        1024, 512, 10, 8, 256)
    policy = RT1Policy(config, backbone_weights=False)
    maps = weight_map(policy.model)
    check_shapes(maps, shapes, policy.state_dict())
    used = {s for m in maps for s in m.sources}
    unused = {n for n in shapes if n.startswith(NET)} - used
    assert all(n.startswith(UNUSED_PREFIXES) for n in unused) and len(used) + len(unused) == 760


def test_a_transformer_of_another_width_is_named_where_it_differs():
    """rt1multirobot's tensors against an RT-1 built 512 wide: the first that does not fit is named in one line."""
    shapes = {k: e.shape for k, e in read_index(INDEXES / "rt1multirobot.index").items()}
    policy = rt1(num_layers=10)
    with pytest.raises(ValueError) as error:
        check_shapes(weight_map(policy.model), shapes, policy.state_dict())
    assert "\n" not in str(error.value) and "(512, 1024)" in str(error.value)


def test_layouts_on_values():
    """Values land where the official layer reads them: a conv, a depthwise conv, the attention, positions."""
    policy = rt1(num_layers=1)
    rng = np.random.default_rng(0)
    state = policy.state_dict()
    maps = weight_map(policy.model)
    official = {}
    for m in maps:
        for s in m.sources:
            official.setdefault(s, None)
    shapes = {k: e.shape for k, e in read_index(INDEXES / "rt1main.index").items()}
    official = {s: rng.standard_normal(shapes[s]).astype(np.float32) for s in official}
    out = convert(official.__getitem__, policy.model)
    stem = official[NET + "_image_tokenizer/_tokenizer/net/layer_with_weights-1/kernel"]  # (3, 3, 3, 40) HWIO
    assert out["model.vision.stem.0.weight"][5, 2, 0, 1] == stem[0, 1, 2, 5]
    depthwise = official[NET + "_image_tokenizer/_tokenizer/net/layer_with_weights-3/depthwise_kernel"]
    assert out["model.vision.blocks.0.block.0.0.weight"][7, 0, 2, 1] == depthwise[2, 1, 7, 0]
    layer = NET + "_transformer/_layers/0/mha1/"
    x = rng.standard_normal(512).astype(np.float32)
    q = np.einsum("d,dhk->hk", x, official[layer + "_query_dense/kernel"]) + official[layer + "_query_dense/bias"]
    v = np.einsum("d,dhk->hk", x, official[layer + "_value_dense/kernel"]) + official[layer + "_value_dense/bias"]
    qkv = out["model.transformer.blocks.0.attn.qkv.weight"] @ torch.from_numpy(x) + out[
        "model.transformer.blocks.0.attn.qkv.bias"]
    torch.testing.assert_close(qkv[:1024], torch.from_numpy(q.reshape(-1)), rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(qkv[2048:], torch.from_numpy(v.reshape(-1)), rtol=1e-4, atol=1e-4)
    heads = rng.standard_normal((8, 128)).astype(np.float32)
    y = np.einsum("hk,hkd->d", heads, official[layer + "_output_dense/kernel"])
    out_weight = out["model.transformer.blocks.0.attn.out.weight"]
    got = out_weight @ torch.from_numpy(heads.reshape(-1))
    torch.testing.assert_close(got, torch.from_numpy(y), rtol=1e-4, atol=1e-4)
    positions = NET + "_transformer/_position_emb/"
    one_hot = np.eye(114, dtype=np.float32)[17]
    dense = one_hot @ official[positions + "kernel"] + official[positions + "bias"]
    torch.testing.assert_close(out["model.transformer.position.weight"][17], torch.from_numpy(dense))
    policy.load_state_dict(out, strict=False)  # every converted tensor fits the module it is meant for
    assert set(out) == {k for k in state if not k.endswith("num_batches_tracked")}


def test_a_checkpoint_with_512_bins_maps():
    """RT-1-X's 512 action bins (its index's head): the converter reads the bin count from the checkpoint."""
    from lerobot_rt1.google.convert import official_config

    shapes = {k: e.shape for k, e in read_index(INDEXES / "rt1main.index").items()}
    head = NET + "_transformer/_output_tokens/"
    shapes[head + "kernel"], shapes[head + "bias"] = (512, 512), (512,)
    config = official_config(shapes, (np.zeros(3), np.ones(3)))
    assert config.num_bins == 512
    policy = RT1Policy(config, backbone_weights=False)
    check_shapes(weight_map(policy.model), shapes, policy.state_dict())
    assert policy.model.transformer.head.weight.shape == (512, 512)
