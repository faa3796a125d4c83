

import pytest
import torch

from lerobot_rt1.configuration_rt1 import token_grid
from lerobot_rt1.film import FiLM
from lerobot_rt1.film_efficientnet import FiLMEfficientNet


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
