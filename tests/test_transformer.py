import torch

from lerobot_rt1.transformer import FeedForward, Transformer, rt1_attention_mask


def test_rt1_mask_rules():
    n, a, t = 2, 3, 3
    mask = rt1_attention_mask(t, n, a, autoregressive=False)
    step = n + a
    assert mask.shape == (t * step, t * step)
    for q in range(t * step):
        for k in range(t * step):
            q_act, k_act = q % step >= n, k % step >= n
            if k > q:
                assert not mask[q, k]  # causal
            elif q_act:
                assert mask[q, k] == (not k_act)  # actions see only image tokens of frames <= own
            else:
                assert mask[q, k]  # image tokens: plain causal
    assert torch.equal(rt1_attention_mask(t, n, a, autoregressive=True), torch.ones_like(mask).tril())


def test_rt1_default_sizes():
    tr = Transformer()
    per_layer = sum(p.numel() for p in tr.blocks[0].parameters())
    assert abs(per_layer - 2.37e6) < 0.02e6  # RT1_REFERENCE: about 2.37 M per layer
    assert tr.blocks[0].attn.qkv.out_features == 3 * 1024 and tr.blocks[0].ff.kind == "linear"
    assert tr.position.num_embeddings == 114


def test_feed_forward_variants():
    x = torch.randn(2, 5, 16)
    for kind in ("linear", "gelu", "swiglu"):
        assert FeedForward(16, 32, kind)(x).shape == x.shape
