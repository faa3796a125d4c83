

import pytest
import torch
from helpers import tiny_config

from lerobot_rt1 import RT1Policy
from lerobot_rt1.film import FiLM
from lerobot_rt1.film_efficientnet import FiLMEfficientNet, RT1Conv2d, token_grid


def test_film_is_identity_at_init():
    film = FiLM(512, 16)
    x = torch.randn(2, 16, 5, 5)
    assert torch.equal(film(x, torch.randn(2, 512)), x)


def test_film_efficientnet_ignores_instruction_at_init():
    enc = FiLMEfficientNet("efficientnet_b0", out_dim=32, image_size=(64, 64)).eval()
    images = torch.rand(2, 3, 64, 64)
    a = enc(images, torch.randn(2, 512))
    b = enc(images, torch.randn(2, 512))
    assert torch.equal(a, b)
    # and it is conditioned once FiLM is trained
    torch.nn.init.normal_(enc.proj_film.mult.weight)
    a, b = enc(images, torch.randn(2, 512)), enc(images, torch.randn(2, 512))
    assert (a - b).abs().max() > 1e-2 * a.abs().max()


def test_b3_has_film_after_each_of_26_mbconv_blocks():
    enc = FiLMEfficientNet("efficientnet_b3", out_dim=512)
    assert len(enc.blocks) == 26 and len(enc.films) == 26
    assert [f.add.out_features for f in enc.films][:3] == [24, 24, 32]
    assert enc.proj_film.add.out_features == 512 and enc.proj.bias is None


def test_token_grid_trap():
    # Keras-style asymmetric padding gives RT-1's 9x9 at 300x300; torchvision's gives 10x10.
    assert token_grid((300, 300), "tf_same") == (9, 9)
    assert token_grid((300, 300), "symmetric") == (10, 10)
    assert token_grid((288, 288), "symmetric") == (9, 9)
    enc = FiLMEfficientNet("efficientnet_b0", out_dim=8, image_size=(300, 300)).eval()
    with torch.no_grad():
        assert enc(torch.rand(1, 3, 300, 300), torch.zeros(1, 512)).shape == (1, 8, 9, 9)
    sym = FiLMEfficientNet("efficientnet_b0", out_dim=8, image_size=(300, 300), padding="symmetric").eval()
    with torch.no_grad():
        assert sym(torch.rand(1, 3, 300, 300), torch.zeros(1, 512)).shape == (1, 8, 10, 10)


def test_any_input_size_is_resized():
    enc = FiLMEfficientNet("efficientnet_b0", out_dim=8, image_size=(64, 64)).eval()
    with torch.no_grad():
        for hw in [(96, 96), (480, 640), (30, 50)]:
            assert enc(torch.rand(1, 3, *hw), torch.zeros(1, 512)).shape == (1, 8, 2, 2)


def test_missing_weights_download_gives_clear_message(monkeypatch, tmp_path):

    monkeypatch.setenv("TORCH_HOME", str(tmp_path))  # empty cache; no network in tests
    monkeypatch.setattr(
        "torch.hub.download_url_to_file",
        lambda *a, **k: (_ for _ in ()).throw(OSError("network unreachable")),
    )
    with pytest.raises(RuntimeError, match="pretrained_backbone_weights=null"):
        FiLMEfficientNet("efficientnet_b0", weights="EfficientNet_B0_Weights.IMAGENET1K_V1")


def test_batchnorm_folding_at_inference_matches_and_follows_weight_changes():
    enc = FiLMEfficientNet("efficientnet_b0", out_dim=16, image_size=(64, 64))
    enc.train()
    for _ in range(3):  # give the BatchNorms non-trivial running statistics
        enc(torch.rand(4, 3, 64, 64), torch.randn(4, 512))
    enc.eval()
    images, context = torch.rand(2, 3, 64, 64), torch.randn(2, 512)
    with torch.enable_grad():
        reference = enc(images, context)  # gradients on: the trained modules themselves
    with torch.no_grad():
        folded = enc(images, context)
        assert enc._folded is not None
        torch.testing.assert_close(folded, reference, rtol=1e-4, atol=1e-5 * reference.abs().max().item())
        enc.top[1].bias.add_(1.0)  # an in-place change of a BN parameter invalidates the copy
        changed = enc(images, context)
    with torch.enable_grad():
        torch.testing.assert_close(changed, enc(images, context), rtol=1e-4, atol=1e-5 * reference.abs().max().item())
    assert (changed - folded).abs().max() > 0.1 * folded.abs().max()


def test_folded_copy_follows_a_move_to_new_storage():
    enc = FiLMEfficientNet("efficientnet_b0", out_dim=8, image_size=(32, 32)).eval()
    images, context = torch.rand(1, 3, 32, 32), torch.randn(1, 512)
    with torch.no_grad():
        enc(images, context)
        first = enc._folded
        enc.to(torch.float64)  # new tensors whose version counters restart at 0
        out = enc(images.double(), context.double())
    assert enc._folded is not first and out.dtype == torch.float64


def _grad_fns(encoder: FiLMEfficientNet) -> list[str]:
    """Names of the autograd nodes that made the outputs of the encoder's stride-1 depthwise convs."""
    def node(out: torch.Tensor):
        fn = out.grad_fn  # under CPU autocast the float32 conv's result is cast back to bfloat16
        return fn.next_functions[0][0] if type(fn).__name__ == "ToCopyBackward0" else fn

    names = []
    for module in encoder.modules():
        if isinstance(module, RT1Conv2d) and module.groups > 1 and module.stride == (1, 1):
            module.register_forward_hook(lambda m, i, out: names.append(type(node(out)).__name__))
    return names


@pytest.mark.parametrize("channels,size,kernel", [(8, 3, 5), (8, 4, 5), (6, 2, 3), (8, 5, 5)])
def test_depthwise_tap_grad_matches_the_convolution_gradient(channels, size, kernel):
    torch.manual_seed(0)
    conv = RT1Conv2d(channels, channels, kernel, padding=kernel // 2, groups=channels, bias=True, cpu_tap_grad=True)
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
    taps, onednn = FiLMEfficientNet(**kwargs), FiLMEfficientNet(**kwargs)
    for module in onednn.modules():
        if isinstance(module, RT1Conv2d):
            module.cpu_tap_grad = False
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


def test_depthwise_tap_grad_is_automatic_and_can_be_turned_off(monkeypatch):
    # on by default for every stride-1 depthwise conv; LEROBOT_RT1_DEPTHWISE_TAP_GRAD=0 when a policy is
    # built leaves them to oneDNN (read then, not when the package is imported)
    tapped = [m for m in RT1Policy(tiny_config()).modules() if isinstance(m, RT1Conv2d) and m.cpu_tap_grad]
    assert tapped and all(m.groups == m.in_channels and m.stride == (1, 1) for m in tapped)
    monkeypatch.setenv("LEROBOT_RT1_DEPTHWISE_TAP_GRAD", "0")
    assert not any(isinstance(m, RT1Conv2d) and m.cpu_tap_grad for m in RT1Policy(tiny_config()).modules())
