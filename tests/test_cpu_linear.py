"""oneDNN's inner product for the transformer's float32 CPU inference on AVX2 CPUs (``cpu_linear``):
the same logits and tokens as ``nn.Linear``, taken only where it should be, refreshed when weights change."""

import pytest
import torch
from helpers import tiny_config
from test_modeling_rt1 import CAM, trained_like

from lerobot_rt1 import RT1Policy, cpu_linear
from lerobot_rt1.modeling_rt1 import OBS_INSTRUCTION
from lerobot_rt1.transformer import Transformer, rt1_attention_mask

pytestmark = pytest.mark.skipif(not torch.backends.mkldnn.is_available(), reason="torch built without oneDNN")


@pytest.fixture
def onednn(monkeypatch):
    """Switch the oneDNN path on or off whatever this CPU is; counts the reorders of weights."""
    state = {"on": True, "reorders": 0}
    monkeypatch.setattr(cpu_linear, "onednn_linear_pays", lambda: state["on"])
    reorder = torch.ops.mkldnn._reorder_linear_weight

    def counting(*args):
        state["reorders"] += 1
        return reorder(*args)

    monkeypatch.setattr(cpu_linear, "_reorder", counting)
    return state


def test_full_size_transformer_gives_the_same_logits(onednn):
    """RT-1's transformer at full width (6 frames x (8 tokens + 11 actions)), whole and with readout rows."""
    torch.manual_seed(0)
    model = Transformer().eval()
    mask = rt1_attention_mask(6, 8, 11, autoregressive=False)
    tokens = torch.randn(2, 6 * 19, 512)
    readout = torch.arange(5 * 19 + 7, 6 * 19)
    with torch.no_grad():
        onednn["on"] = False
        dense, dense_rows = model(tokens, mask), model(tokens, mask, readout)
        onednn["on"] = True
        fast, fast_rows = model(tokens, mask), model(tokens, mask, readout)
    assert onednn["reorders"] > 0
    torch.testing.assert_close(fast, dense, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(fast_rows, dense_rows, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(fast_rows, fast[:, readout], atol=1e-4, rtol=1e-4)


def test_policy_chooses_the_same_tokens(onednn):
    """Closed loop on a model whose logits answer every frame and instruction: the same logits up to float32
    rounding, and so the same tokens (where the two best logits do not tie)."""
    policy = trained_like(RT1Policy(tiny_config(action_dim=7)))
    generator = torch.Generator().manual_seed(3)
    observations = [{CAM: torch.rand(2, 3, 48, 64, generator=generator),
                     OBS_INSTRUCTION: torch.randn(2, 512, generator=generator)} for _ in range(8)]

    def roll(on: bool) -> torch.Tensor:
        onednn["on"] = on
        policy.reset()
        with torch.no_grad():
            return torch.stack([policy.step_logits(o) for o in observations])

    dense, fast = roll(False), roll(True)
    assert (dense[1:] - dense[:-1]).abs().amax() > 1e-3 and (dense[:, 0] - dense[:, 1]).abs().amax() > 1e-3
    torch.testing.assert_close(fast, dense, atol=1e-5, rtol=1e-5)
    top2 = dense.topk(2, dim=-1).values
    untied = (top2[..., 0] - top2[..., 1]) > 1e-5
    assert (fast.argmax(-1) == dense.argmax(-1))[untied].all()
    assert len({tuple(t.flatten().tolist()) for t in dense.argmax(-1)}) > 2  # the tokens move


def test_taken_only_for_float32_cpu_inference(onednn):
    layer = cpu_linear.RT1Linear(16, 8)
    x = torch.randn(3, 16)
    layer(x).sum().backward()  # autograd: nn.Linear's path
    assert onednn["reorders"] == 0 and layer.weight.grad is not None
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        assert layer(x).dtype == torch.bfloat16
    with torch.no_grad():
        layer.double()(x.double())
    assert onednn["reorders"] == 0
    with torch.inference_mode():
        layer.float()(x)
    assert onednn["reorders"] == 1


def test_reordered_weight_follows_the_weights(onednn):
    """An optimizer step, ``load_state_dict`` and ``.data`` replacement all reach the next inference."""
    torch.manual_seed(0)
    layer, reference = cpu_linear.RT1Linear(16, 8), torch.nn.Linear(16, 8)
    x = torch.randn(4, 16)

    def same() -> None:
        reference.load_state_dict(layer.state_dict())
        with torch.no_grad():
            torch.testing.assert_close(layer(x), reference(x))

    same()
    with torch.no_grad():
        layer(x)
    assert onednn["reorders"] == 1  # made once, then reused
    optimizer = torch.optim.SGD(layer.parameters(), lr=0.5)
    layer(torch.randn(4, 16)).square().sum().backward()
    optimizer.step()
    same()
    layer.load_state_dict({"weight": torch.randn(8, 16), "bias": torch.randn(8)})
    same()
    layer.weight.data = torch.randn(8, 16)
    same()
    assert onednn["reorders"] == 4


@pytest.mark.parametrize(("capability", "vendor", "pays"), [
    ("AVX2", "GenuineIntel", True), ("AVX512", "GenuineIntel", False), ("AVX512", "AuthenticAMD", True),
    ("AVX2", "AuthenticAMD", True), ("DEFAULT", "AuthenticAMD", False), ("DEFAULT", "GenuineIntel", False)])
def test_pays_on_amd_and_avx2_cpus(monkeypatch, capability, vendor, pays):
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: capability)
    monkeypatch.setattr(cpu_linear, "_cpu_vendor", lambda: vendor)
    cpu_linear.onednn_linear_pays.cache_clear()
    try:
        assert cpu_linear.onednn_linear_pays() is pays
    finally:
        cpu_linear.onednn_linear_pays.cache_clear()


def test_reordered_weights_go_with_their_layer(onednn):
    import copy
    import gc

    layer = cpu_linear.RT1Linear(16, 8)
    with torch.no_grad():
        layer(torch.randn(2, 16))
        twin = copy.deepcopy(layer)  # nothing of the cache in the module: copies and saves as nn.Linear does
        torch.testing.assert_close(twin(torch.ones(2, 16)), layer(torch.ones(2, 16)))
    key = id(layer.weight)
    assert key in cpu_linear._REORDERED
    del layer
    gc.collect()
    assert key not in cpu_linear._REORDERED
