"""CPU speed-ups (``cpu_speed``): the same numbers as the plain modules, taken only where they should be,
refreshed when weights change, tied to the module that owns them, each an option of ``RT1Config``.

oneDNN's inner product for the transformer's float32 CPU inference; BatchNorm folding for gradient-free
evaluation; the tap-by-tap depthwise weight gradient; float32 depthwise convs under CPU autocast."""

import copy

import pytest
import torch
from helpers import tiny_config
from test_modeling_rt1 import CAM, trained_like

from lerobot_rt1 import RT1Policy, cpu_features, cpu_speed
from lerobot_rt1.cpu_speed import CPUDepthwiseConv2d, OneDNNLinear, speed_up_encoder, speed_up_transformer
from lerobot_rt1.film_efficientnet import FiLMEfficientNet
from lerobot_rt1.modeling_rt1 import OBS_INSTRUCTION
from lerobot_rt1.transformer import Linear, Transformer, rt1_attention_mask

onednn_only = pytest.mark.skipif(not torch.backends.mkldnn.is_available(), reason="torch built without oneDNN")


@pytest.fixture
def reorders(monkeypatch):
    """Counts the reorders of weights into oneDNN's layout."""
    state = {"count": 0}
    reorder = cpu_speed._reorder

    def counting(*args):
        state["count"] += 1
        return reorder(*args)

    monkeypatch.setattr(cpu_speed, "_reorder", counting)
    return state


@onednn_only
def test_full_size_transformer_gives_the_same_logits(reorders):
    """RT-1's transformer at full width (6 frames x (8 tokens + 11 actions)), whole and with readout rows."""
    torch.manual_seed(0)
    dense = Transformer().eval()
    fast = copy.deepcopy(dense)
    speed_up_transformer(fast)
    assert not any(type(m) is Linear for m in fast.modules())
    mask = rt1_attention_mask(6, 8, 11, autoregressive=False)
    tokens = torch.randn(2, 6 * 19, 512)
    readout = torch.arange(5 * 19 + 7, 6 * 19)
    with torch.no_grad():
        expected, expected_rows = dense(tokens, mask), dense(tokens, mask, readout)
        got, got_rows = fast(tokens, mask), fast(tokens, mask, readout)
    assert reorders["count"] > 0
    torch.testing.assert_close(got, expected, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(got_rows, expected_rows, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(got_rows, got[:, readout], atol=1e-4, rtol=1e-4)


@onednn_only
def test_policy_chooses_the_same_tokens():
    """Closed loop on a model whose logits answer every frame and instruction: the same logits up to float32
    rounding, and so the same tokens (where the two best logits do not tie)."""
    plain = trained_like(RT1Policy(tiny_config(action_dim=7, cpu_onednn_linear=False)))
    fast = RT1Policy(tiny_config(action_dim=7, cpu_onednn_linear=True))
    fast.load_state_dict(plain.state_dict())
    assert any(isinstance(m, OneDNNLinear) for m in fast.modules())
    assert not any(isinstance(m, OneDNNLinear) for m in plain.modules())
    generator = torch.Generator().manual_seed(3)
    observations = [{CAM: torch.rand(2, 3, 48, 64, generator=generator),
                     OBS_INSTRUCTION: torch.randn(2, 512, generator=generator)} for _ in range(8)]

    def roll(policy) -> torch.Tensor:
        policy.eval().reset()
        with torch.no_grad():
            return torch.stack([policy.step_logits(o) for o in observations])

    dense, got = roll(plain), roll(fast)
    assert (dense[1:] - dense[:-1]).abs().amax() > 1e-3 and (dense[:, 0] - dense[:, 1]).abs().amax() > 1e-3
    torch.testing.assert_close(got, dense, atol=1e-5, rtol=1e-5)
    top2 = dense.topk(2, dim=-1).values
    untied = (top2[..., 0] - top2[..., 1]) > 1e-5
    assert (got.argmax(-1) == dense.argmax(-1))[untied].all()
    assert len({tuple(t.flatten().tolist()) for t in dense.argmax(-1)}) > 2  # the tokens move


@onednn_only
def test_taken_only_for_float32_cpu_inference(reorders):
    layer = OneDNNLinear(16, 8)
    x = torch.randn(3, 16)
    layer(x).sum().backward()  # autograd: nn.Linear's path
    assert reorders["count"] == 0 and layer.weight.grad is not None
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        assert layer(x).dtype == torch.bfloat16
    with torch.no_grad():
        layer.double()(x.double())
    assert reorders["count"] == 0
    with torch.inference_mode():
        layer.float()(x)
    assert reorders["count"] == 1


@onednn_only
def test_reordered_weight_follows_the_weights(reorders):
    """An optimizer step, ``load_state_dict`` and ``.data`` replacement all reach the next inference."""
    torch.manual_seed(0)
    layer, reference = OneDNNLinear(16, 8), torch.nn.Linear(16, 8)
    x = torch.randn(4, 16)

    def same() -> None:
        reference.load_state_dict(layer.state_dict())
        with torch.no_grad():
            torch.testing.assert_close(layer(x), reference(x))

    same()
    with torch.no_grad():
        layer(x)
    assert reorders["count"] == 1  # made once, then reused
    optimizer = torch.optim.SGD(layer.parameters(), lr=0.5)
    layer(torch.randn(4, 16)).square().sum().backward()
    optimizer.step()
    same()
    layer.load_state_dict({"weight": torch.randn(8, 16), "bias": torch.randn(8)})
    same()
    layer.weight.data = torch.randn(8, 16)
    same()
    assert reorders["count"] == 4


@pytest.mark.parametrize(("capability", "vendor", "pays"), [
    ("AVX2", "GenuineIntel", True), ("AVX512", "GenuineIntel", False), ("AVX512", "AuthenticAMD", True),
    ("AVX2", "AuthenticAMD", True), ("DEFAULT", "AuthenticAMD", False), ("DEFAULT", "GenuineIntel", False)])
def test_pays_on_amd_and_avx2_cpus(monkeypatch, capability, vendor, pays):
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: capability)
    monkeypatch.setattr(cpu_features, "_cpu_vendor", lambda: vendor)
    cpu_features.onednn_linear_pays.cache_clear()
    try:
        assert cpu_features.onednn_linear_pays() is pays
    finally:
        cpu_features.onednn_linear_pays.cache_clear()


@onednn_only
def test_reordered_weights_belong_to_their_layer(reorders):
    """The reordered copy lives in the layer (never in its state dict) and goes with ``.to()``, ``.train()`` and
    ``release()``."""
    layer = OneDNNLinear(16, 8)
    x = torch.randn(2, 16)
    with torch.no_grad():
        layer(x)
        assert layer._packed and set(layer.state_dict()) == {"weight", "bias"}
        twin = copy.deepcopy(layer)
        torch.testing.assert_close(twin(torch.ones(2, 16)), layer(torch.ones(2, 16)))
        for free in (layer.release, lambda: layer.to(torch.float32), lambda: layer.train()):
            layer(x)
            assert layer._packed
            free()
            assert not layer._packed


def test_each_speedup_is_an_option_of_the_config(monkeypatch):
    """None: on where it pays (the oneDNN linear on AMD / AVX2 CPUs only); False: the plain modules."""
    def built(**options):
        policy = RT1Policy(tiny_config(**options))
        convs = [m for m in policy.modules() if isinstance(m, CPUDepthwiseConv2d)]
        return {"tap_grad": any(m.tap_grad for m in convs), "float32": any(m.float32_under_autocast for m in convs),
                "fold": policy.model.vision.folded is not None,
                "onednn": any(isinstance(m, OneDNNLinear) for m in policy.modules())}

    for pays in (True, False):
        monkeypatch.setattr(cpu_speed, "onednn_linear_pays", lambda pays=pays: pays)
        # the oneDNN linear only where the CPU takes it and the transformer is RT-1's width (it costs at 128)
        assert built() == {"tap_grad": True, "float32": True, "fold": True, "onednn": False}  # 64 wide
        wide = dict(dim_model=cpu_speed.ONEDNN_LINEAR_MIN_WIDTH, num_heads=2, head_dim=32)
        assert built(**wide) == {"tap_grad": True, "float32": True, "fold": True, "onednn": pays}
        assert built(**wide, cpu_onednn_linear=True)["onednn"] and built(cpu_onednn_linear=True)["onednn"]
    off = dict(cpu_depthwise_tap_grad=False, cpu_float32_depthwise=False, cpu_fold_batchnorm=False,
               cpu_onednn_linear=False)
    assert built(**off) == dict.fromkeys(("tap_grad", "float32", "fold", "onednn"), False)
    assert not any(isinstance(m, CPUDepthwiseConv2d) for m in RT1Policy(tiny_config(**off)).modules())
    tapped = [m for m in RT1Policy(tiny_config()).modules() if isinstance(m, CPUDepthwiseConv2d) and m.tap_grad]
    assert tapped and all(m.groups == m.in_channels and m.stride == (1, 1) for m in tapped)


def _encoder(fold: bool = True, tap_grad: bool = True, **kwargs) -> FiLMEfficientNet:
    encoder = FiLMEfficientNet(**kwargs)
    speed_up_encoder(encoder, tap_grad=tap_grad, fold=fold)
    return encoder


def test_batchnorm_folding_at_inference_matches_and_follows_weight_changes():
    enc = _encoder(backbone="efficientnet_b0", out_dim=16, image_size=(64, 64))
    enc.train()
    for _ in range(3):  # give the BatchNorms non-trivial running statistics
        enc(torch.rand(4, 3, 64, 64), torch.randn(4, 512))
    enc.eval()
    images, context = torch.rand(2, 3, 64, 64), torch.randn(2, 512)
    with torch.enable_grad():
        reference = enc(images, context)  # gradients on: the trained modules themselves
    with torch.no_grad():
        folded = enc(images, context)
        assert enc.folded._copies
        torch.testing.assert_close(folded, reference, rtol=1e-4, atol=1e-5 * reference.abs().max().item())
        enc.top[1].bias.add_(1.0)  # an in-place change of a BN parameter invalidates the copy
        changed = enc(images, context)
    with torch.enable_grad():
        torch.testing.assert_close(changed, enc(images, context), rtol=1e-4, atol=1e-5 * reference.abs().max().item())
    assert (changed - folded).abs().max() > 0.1 * folded.abs().max()


def test_folded_copies_belong_to_the_encoder():
    """``.to()`` (new storage) and ``.train()`` free the copies; the next gradient-free call makes them again,
    on the new dtype. Nothing of them is in the state dict."""
    enc = _encoder(backbone="efficientnet_b0", out_dim=8, image_size=(32, 32)).eval()
    keys = set(enc.state_dict())
    images, context = torch.rand(1, 3, 32, 32), torch.randn(1, 512)
    with torch.no_grad():
        enc(images, context)
        first = enc.folded._copies
        assert first and set(enc.state_dict()) == keys
        enc.to(torch.float64)
        assert not enc.folded._copies
        out = enc(images.double(), context.double())
    assert enc.folded._copies and enc.folded._copies is not first and out.dtype == torch.float64
    enc.train()
    assert not enc.folded._copies


def _grad_fns(encoder: FiLMEfficientNet) -> list[str]:
    """Names of the autograd nodes that made the outputs of the encoder's stride-1 depthwise convs."""
    def node(out: torch.Tensor):
        fn = out.grad_fn  # under CPU autocast the float32 conv's result is cast back to bfloat16
        return fn.next_functions[0][0] if type(fn).__name__ == "ToCopyBackward0" else fn

    names = []
    for module in encoder.modules():
        if isinstance(module, CPUDepthwiseConv2d) and module.stride == (1, 1):
            module.register_forward_hook(lambda m, i, out: names.append(type(node(out)).__name__))
    return names


@pytest.mark.parametrize("channels,size,kernel", [(8, 3, 5), (8, 4, 5), (6, 2, 3), (8, 5, 5)])
def test_depthwise_tap_grad_matches_the_convolution_gradient(channels, size, kernel):
    torch.manual_seed(0)
    conv = CPUDepthwiseConv2d(channels, channels, kernel, padding=kernel // 2, groups=channels, bias=True,
                              tap_grad=True)
    torch.nn.init.normal_(conv.bias)
    x = torch.randn(3, channels, size, size).contiguous(memory_format=torch.channels_last).requires_grad_(True)
    grad = torch.randn(3, channels, size, size)
    out = conv(x)
    # taken only where the kernel is larger than the map
    assert ("Tap" in type(out.grad_fn).__name__) == (kernel > size), type(out.grad_fn).__name__
    ours = torch.autograd.grad(out, (x, conv.weight, conv.bias), grad)
    reference = torch.nn.functional.conv2d(x, conv.weight, conv.bias, padding=kernel // 2, groups=channels)
    torch.testing.assert_close(out, reference)
    for a, b in zip(ours, torch.autograd.grad(reference, (x, conv.weight, conv.bias), grad), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("amp", [False, True])
def test_encoder_gradients_with_and_without_depthwise_tap_grad(amp):
    # B0 at 96x96: its 5x5 stage runs on 3x3 maps, where the tap-by-tap weight gradient is used
    torch.manual_seed(0)
    kwargs = dict(backbone="efficientnet_b0", out_dim=16, image_size=(96, 96), stochastic_depth=0.0)
    taps, onednn = _encoder(**kwargs), _encoder(tap_grad=False, **kwargs)
    for film in taps.films:  # conditioned, so FiLM's gradients are not zero
        torch.nn.init.normal_(film.mult.weight, std=0.01)
    onednn.load_state_dict(taps.state_dict())
    names = _grad_fns(taps)
    images, context = torch.rand(4, 3, 96, 96), torch.randn(4, 512)
    grads = []
    for encoder in (taps, onednn):
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=amp):
            encoder(images, context).float().square().mean().backward()
        grads.append({n: p.grad for n, p in encoder.named_parameters()})
    assert sum("Tap" in name for name in names) == 3, names  # the three stride-1 blocks of stage 6
    assert grads[0].keys() == grads[1].keys()
    for name, grad in grads[0].items():
        scale = grads[1][name].abs().max().clamp_min(1e-12)
        assert ((grad - grads[1][name]).abs().max() / scale) < (0.05 if amp else 1e-3), name
