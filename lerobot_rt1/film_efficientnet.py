"""FiLM-EfficientNet: RT-1's language-conditioned image encoder, built from torchvision's blocks.

torchvision's EfficientNet ``features`` are ``[stem, stage 1..7, top 1x1 conv]``; each stage holds
MBConv blocks (B3: 2, 3, 3, 5, 5, 6, 2 = 26 blocks). RT-1 puts a FiLM layer after **every** MBConv
block, keeps the 1x1 top conv (384 -> 1536, BN, SiLU), then adds a bias-free 1x1 conv to the token
width and one more FiLM (``film_efficientnet_encoder.py`` / ``pretrained_efficientnet_encoder.py``).

The token-grid trap: Keras builds RT-1's B3 without a known input size, so its stride-2 "same"
padding is always asymmetric (0 before / 1 after for 3x3 kernels, 1 / 2 for 5x5) and a 300x300
frame ends as a 9x9 grid (81 tokens, the paper's 9 x 9 x 512). torchvision pads symmetrically and
gives 10x10 at 300x300. ``padding="tf_same"`` (default) reproduces the Keras padding on every
stride-2 conv, so 300x300 gives 9x9; ``padding="symmetric"`` keeps torchvision's (9x9 at 288x288).
"""

import torch
import torch.nn.functional as F
import torchvision
from torch import Tensor, nn

from lerobot_rt1.configuration_rt1 import IMAGENET_MEAN, IMAGENET_STD, PADDING_MODES
from lerobot_rt1.film import FiLM


class KerasPaddedConv2d(nn.Conv2d):
    """torchvision's conv, with ``keras_padding``: Keras' size-agnostic stride-2 "same" padding, ``k//2 - 1``
    before and ``k//2`` after (RT-1's 9x9 grid at 300x300), in place of the conv's own."""

    def __init__(self, *args, keras_padding: bool = False, **kwargs):
        super().__init__(*args, **kwargs)
        self.keras_padding = keras_padding

    def forward(self, x: Tensor) -> Tensor:
        if self.keras_padding:
            kh, kw = self.kernel_size
            x = F.pad(x, (kw // 2 - 1, kw // 2, kh // 2 - 1, kh // 2))
        return self.convolve(x)

    def convolve(self, x: Tensor) -> Tensor:
        """The convolution of the padded input (a subclass may compute it otherwise)."""
        return super().forward(x)


def _pad_as_keras(module: nn.Module) -> None:
    """Swap, in place and sharing the weights, every stride-2 conv for a ``keras_padding`` one."""
    for name, child in module.named_children():
        if not isinstance(child, nn.Conv2d):
            _pad_as_keras(child)
            continue
        if child.stride != (2, 2):
            continue
        conv = KerasPaddedConv2d(child.in_channels, child.out_channels, child.kernel_size, stride=child.stride,
                                 padding=0, groups=child.groups, bias=child.bias is not None,
                                 device=child.weight.device, keras_padding=True)
        conv.weight, conv.bias = child.weight, child.bias
        setattr(module, name, conv)


def build_efficientnet(name: str, weights: str | None, stochastic_depth: float = 0.2) -> nn.Sequential:
    """torchvision ``efficientnet_*`` features, optionally with ImageNet weights, with a clear error."""
    if not name.startswith("efficientnet_b"):
        raise ValueError(f"vision_backbone must be a torchvision EfficientNet (efficientnet_b0..b7), got {name!r}")
    try:
        builder = getattr(torchvision.models, name)
    except AttributeError as e:
        raise ValueError(f"torchvision has no backbone named {name!r}") from e
    try:
        return builder(weights=weights, stochastic_depth_prob=stochastic_depth).features
    except (OSError, RuntimeError, ValueError, KeyError) as e:
        raise RuntimeError(
            f"Could not load the backbone weights {weights!r} for {name!r} ({type(e).__name__}: {e}). "
            "torchvision downloads them on first use into its hub cache (~/.cache/torch/hub/checkpoints). "
            "Without network access, place the file there, or train from scratch with "
            "`--policy.pretrained_backbone_weights=null`."
        ) from e


class FiLMEfficientNet(nn.Module):
    """Images + instruction embedding -> a grid of conditioned tokens.

    Args:
        backbone: torchvision EfficientNet name (RT-1: ``efficientnet_b3``).
        weights: torchvision weights enum name (e.g. ``EfficientNet_B3_Weights.IMAGENET1K_V1``) or None.
        out_dim: D, channels of the output tokens (RT-1: 512).
        context_dim: size of the instruction embedding (USE: 512).
        image_size: (H, W) every frame is resized to before the backbone (RT-1: 300x300).
        padding: ``"tf_same"`` or ``"symmetric"`` (see the module docstring).
        use_film: if False, no FiLM layers are built and the context is ignored.
        stochastic_depth: per-block drop probability of the MBConv residual branches in training
            (0.2 in both torchvision and the Keras EfficientNet RT-1 builds on).
        mean / std: the input normalisation ``(x - mean) / std`` per RGB channel (ImageNet's by default).
        batch_norm_eps: every BatchNorm's epsilon; None keeps torchvision's (Keras: 1e-3).
    """

    def __init__(
        self,
        backbone: str = "efficientnet_b3",
        weights: str | None = None,
        out_dim: int = 512,
        context_dim: int = 512,
        image_size: tuple[int, int] = (300, 300),
        padding: str = "tf_same",
        use_film: bool = True,
        stochastic_depth: float = 0.2,
        mean: tuple[float, float, float] = IMAGENET_MEAN,
        std: tuple[float, float, float] = IMAGENET_STD,
        batch_norm_eps: float | None = None,
    ):
        super().__init__()
        if padding not in PADDING_MODES:
            raise ValueError(f"Unknown backbone padding {padding!r}; expected one of {PADDING_MODES}.")
        features = build_efficientnet(backbone, weights, stochastic_depth)
        if padding == "tf_same":
            _pad_as_keras(features)
        if batch_norm_eps is not None:
            for norm in features.modules():
                if isinstance(norm, nn.BatchNorm2d):
                    norm.eps = batch_norm_eps
        self.image_size = tuple(image_size)
        self.use_film = use_film
        self.stem = features[0]
        self.blocks = nn.ModuleList(block for stage in features[1:-1] for block in stage)
        self.top = features[-1]
        self.proj = nn.Conv2d(self.top.out_channels, out_dim, kernel_size=1, bias=False)
        if use_film:
            self.films = nn.ModuleList(FiLM(context_dim, block.out_channels) for block in self.blocks)
            self.proj_film = FiLM(context_dim, out_dim)
        self.register_buffer("mean", torch.tensor(mean, dtype=torch.float32).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(std, dtype=torch.float32).view(1, 3, 1, 1), persistent=False)
        # Set by ``cpu_speed`` (``cpu_fold_batchnorm``): BatchNorm-folded copies for gradient-free evaluation.
        self.folded = None

    def train(self, mode: bool = True):
        if self.folded is not None:
            self.folded.clear()
        return super().train(mode)

    def _apply(self, fn, recurse=True):
        if self.folded is not None:
            self.folded.clear()
        return super()._apply(fn, recurse)

    def _backbone(self) -> tuple[nn.Module, nn.ModuleList, nn.Module]:
        """The stem, blocks and top to run: the trained modules, or their BatchNorm-folded copies (``folded``)
        for gradient-free evaluation."""
        if self.folded is None or self.training or torch.is_grad_enabled():
            return self.stem, self.blocks, self.top
        return self.folded.of(self.stem, self.blocks, self.top)

    def forward(self, images: Tensor, context: Tensor | None) -> Tensor:
        """images: (B, 3, H, W) float in [0, 1], any size; context: (B, context_dim) -> (B, D, h, w)."""
        return self._encode(*self._backbone(), images, context)

    def compile_network(self, **kwargs) -> None:
        """``torch.compile`` the network itself (``_encode``); choosing the folded copies stays eager."""
        self._encode = torch.compile(self._encode, **kwargs)

    def _encode(self, stem: nn.Module, blocks: nn.ModuleList, top: nn.Module, images: Tensor,
                context: Tensor | None) -> Tensor:
        if images.shape[-2:] != self.image_size:
            images = F.interpolate(images, size=self.image_size, mode="bilinear", align_corners=False)
        # Channels-last activations: measurably faster convolutions on CPU (oneDNN) and GPU.
        x = stem(((images - self.mean) / self.std).contiguous(memory_format=torch.channels_last))
        if self.use_film:
            for block, film in zip(blocks, self.films, strict=True):
                x = film(block(x), context)
            return self.proj_film(self.proj(top(x)), context)
        for block in blocks:
            x = block(x)
        return self.proj(top(x))
