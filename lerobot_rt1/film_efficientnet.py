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

from __future__ import annotations

import copy
import os

import torch
import torch.nn.functional as F
import torchvision
from torch import Tensor, nn
from torch.nn.utils.fusion import fuse_conv_bn_eval
from torchvision.ops.misc import Conv2dNormActivation

from lerobot_rt1.configuration_rt1 import IMAGENET_MEAN, IMAGENET_STD, PADDING_MODES
from lerobot_rt1.film import FiLM


def depthwise_tap_grad() -> bool:
    """Whether new encoders sum their stride-1 depthwise weight gradients tap by tap on the CPU (the default);
    ``LEROBOT_RT1_DEPTHWISE_TAP_GRAD=0`` in the environment when an encoder is built leaves them to oneDNN,
    to compare the two."""
    return os.environ.get("LEROBOT_RT1_DEPTHWISE_TAP_GRAD", "1") != "0"


class _DepthwiseConvTapGrad(torch.autograd.Function):
    """A stride-1 depthwise conv whose weight gradient is summed tap by tap.

    The forward and the input gradient are oneDNN's; the weight gradient of tap (i, j) is
    ``sum_{n, h, w} x_pad[n, c, h + i, w + j] * grad[n, c, h, w]``, k*k multiply-sums over the batch.
    Where the kernel is larger than the feature map (EfficientNet's 5x5 stage on 3x3 maps, from
    96x96 frames), oneDNN's CPU weight-gradient kernel is many times slower than this sum.
    """

    @staticmethod
    def forward(ctx, x: Tensor, weight: Tensor, bias: Tensor | None, padding: tuple[int, int]) -> Tensor:
        ctx.save_for_backward(x, weight)
        ctx.padding, ctx.has_bias = padding, bias is not None
        return F.conv2d(x, weight, bias, padding=padding, groups=weight.shape[0])

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad: Tensor):
        x, weight = ctx.saved_tensors
        (ph, pw), (kh, kw), (ho, wo) = ctx.padding, weight.shape[-2:], grad.shape[-2:]
        grad_x = grad_w = grad_b = None
        if ctx.needs_input_grad[0]:
            grad_x = torch.ops.aten.convolution_backward(
                grad, x, weight, None, (1, 1), ctx.padding, (1, 1), False, (0, 0), weight.shape[0],
                (True, False, False))[0]
        if ctx.needs_input_grad[1]:
            padded = F.pad(x, (pw, pw, ph, ph))
            taps = [(padded[:, :, i : i + ho, j : j + wo] * grad).sum((0, 2, 3)) for i in range(kh) for j in range(kw)]
            grad_w = torch.stack(taps, dim=1).view_as(weight)
        if ctx.has_bias and ctx.needs_input_grad[2]:
            grad_b = grad.sum((0, 2, 3))
        return grad_x, grad_w, grad_b, None


class RT1Conv2d(nn.Conv2d):
    """torchvision's conv with three switches, set where the backbone is built.

    ``tf_same``: Keras' size-agnostic stride-2 "same" padding, ``k//2 - 1`` before and ``k//2`` after
    (RT-1's 9x9 grid at 300x300).

    ``float32_on_cpu_autocast``: under CPU autocast (``--policy.use_amp=true`` on a CPU), run this
    conv in float32 and hand a bfloat16 result on. Meant for depthwise convs with 5x5 kernels or
    stride 2, whose oneDNN bfloat16 kernels are slower than its float32 ones.

    ``cpu_tap_grad``: a stride-1 depthwise conv computes, on a CPU, with gradients and where its
    kernel is larger than its input map, its weight gradient tap by tap (``_DepthwiseConvTapGrad``):
    the same gradient up to float rounding, faster than oneDNN's kernel for that case.
    """

    def __init__(self, *args, tf_same: bool = False, float32_on_cpu_autocast: bool = False,
                 cpu_tap_grad: bool = False, **kwargs):
        super().__init__(*args, **kwargs)
        self.tf_same = tf_same
        self.float32_on_cpu_autocast = float32_on_cpu_autocast
        self.cpu_tap_grad = cpu_tap_grad

    def forward(self, x: Tensor) -> Tensor:
        if self.tf_same:
            kh, kw = self.kernel_size
            x = F.pad(x, (kw // 2 - 1, kw // 2, kh // 2 - 1, kh // 2))
        if self.float32_on_cpu_autocast and x.device.type == "cpu" and torch.is_autocast_enabled("cpu"):
            dtype = torch.get_autocast_dtype("cpu")
            with torch.autocast("cpu", enabled=False):
                return self._conv(x.float()).to(dtype)
        return self._conv(x)

    def _conv(self, x: Tensor) -> Tensor:
        overhangs = any(k > size for k, size in zip(self.kernel_size, x.shape[-2:], strict=True))
        if (self.cpu_tap_grad and overhangs and x.device.type == "cpu" and torch.is_grad_enabled()
                and self.weight.requires_grad and not torch.is_autocast_enabled("cpu")):
            return _DepthwiseConvTapGrad.apply(x, self.weight, self.bias, self.padding)
        return super().forward(x)


def _adapt_convs(module: nn.Module, tf_same: bool, cpu_tap_grad: bool) -> None:
    """Swap, in place and sharing the weights, every stride-2 conv for a ``tf_same`` RT1Conv2d (when
    asked), every depthwise conv with a kernel above 3 or stride 2 for a float32-on-CPU-autocast one,
    and every stride-1 depthwise conv for a ``cpu_tap_grad`` one (unless turned off)."""
    for name, child in module.named_children():
        if not isinstance(child, nn.Conv2d):
            _adapt_convs(child, tf_same, cpu_tap_grad)
            continue
        strided = child.stride == (2, 2)
        depthwise = child.groups > 1 and child.groups == child.in_channels
        slow_in_bf16 = depthwise and (strided or max(child.kernel_size) > 3)
        tap_grad = (cpu_tap_grad and depthwise and child.out_channels == child.in_channels
                    and child.stride == child.dilation == (1, 1) and child.padding_mode == "zeros")
        if not ((tf_same and strided) or slow_in_bf16 or tap_grad):
            continue
        conv = RT1Conv2d(
            child.in_channels,
            child.out_channels,
            child.kernel_size,
            stride=child.stride,
            padding=0 if tf_same and strided else child.padding,
            groups=child.groups,
            bias=child.bias is not None,
            device=child.weight.device,
            tf_same=tf_same and strided,
            float32_on_cpu_autocast=slow_in_bf16,
            cpu_tap_grad=tap_grad,
        )
        conv.weight = child.weight
        conv.bias = child.bias
        setattr(module, name, conv)


def _fold_batchnorm(module: nn.Module) -> nn.Module:
    """In place: every (conv, BatchNorm) pair of torchvision's Conv2dNormActivation becomes one conv."""
    for child in module.modules():
        if isinstance(child, Conv2dNormActivation) and isinstance(child[1], nn.BatchNorm2d):
            child[0] = fuse_conv_bn_eval(child[0].eval(), child[1].eval())
            child[1] = nn.Identity()
    return module.eval()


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
        _adapt_convs(features, tf_same=padding == "tf_same", cpu_tap_grad=depthwise_tap_grad())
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
        self._folded: tuple[tuple[tuple[int, int], ...], nn.Module, nn.ModuleList, nn.Module] | None = None

    def _backbone(self) -> tuple[nn.Module, nn.ModuleList, nn.Module]:
        """The stem, blocks and top to run: the trained modules, or, for gradient-free evaluation,
        copies with every BatchNorm folded into its conv (same outputs, ~10% faster on CPU).
        The copies are rebuilt whenever a weight or BN statistic has changed since they were made."""
        if self.training or torch.is_grad_enabled():
            return self.stem, self.blocks, self.top
        parts = (self.stem, self.blocks, self.top)
        # Storage and version of every tensor: a moved (``.to``), reloaded or updated weight is seen.
        version = tuple(
            (t.data_ptr(), t._version) for part in parts for t in (*part.parameters(), *part.buffers())
        )
        if self._folded is None or self._folded[0] != version:
            self._folded = (version, *(_fold_batchnorm(copy.deepcopy(part)) for part in parts))
        return self._folded[1:]

    def forward(self, images: Tensor, context: Tensor | None) -> Tensor:
        """images: (B, 3, H, W) float in [0, 1], any size; context: (B, context_dim) -> (B, D, h, w)."""
        return self._encode(*self._backbone(), images, context)

    def compile(self, **kwargs) -> None:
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


def token_grid(image_size: tuple[int, int], padding: str) -> tuple[int, int]:
    """(h, w) of the output grid: EfficientNet halves the size five times (stem + 4 stride-2 stages),
    rounding down with ``tf_same`` padding and up with ``symmetric`` padding (300 -> 9 or 10)."""
    def shrink(size: int) -> int:
        for _ in range(5):
            size = size // 2 if padding == "tf_same" else -(-size // 2)
        return size

    return shrink(image_size[0]), shrink(image_size[1])
