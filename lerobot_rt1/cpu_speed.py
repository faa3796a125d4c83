"""CPU speed-ups: the same RT-1, computed faster on a CPU. Nothing here changes what the model computes
(up to float rounding), its parameters or its state dict.

Each speed-up is a named option of ``RT1Config`` (``None``: on where it was measured to pay,
``docs/performance.md``); ``apply_cpu_speedups`` swaps the modules it concerns, sharing their weights,
when ``RT1`` is built:

- ``cpu_depthwise_tap_grad``: a stride-1 depthwise conv whose kernel is larger than its feature map
  (EfficientNet's 5x5 stage on 3x3 maps, from frames below ~160 px) computes its weight gradient as k*k
  multiply-sums over the batch, where oneDNN's CPU kernel is many times slower (training);
- ``cpu_float32_depthwise``: under CPU bfloat16 autocast, depthwise convs with a 5x5 kernel or stride 2
  run in float32, whose oneDNN kernels are faster than the bfloat16 ones (training and acting with amp);
- ``cpu_fold_batchnorm``: gradient-free evaluation runs a copy of the backbone with every BatchNorm folded
  into its conv (acting; the copy belongs to the encoder and goes with ``.to()``, ``.train()`` or a weight
  change);
- ``cpu_onednn_linear``: the transformer's linear layers run oneDNN's inner product on a weight reordered
  once into its blocked layout (float32 acting on AMD and AVX2 CPUs, where MKL's sgemm reaches a fraction
  of the machine at RT-1's shapes; automatic only for transformers of RT-1's width, it costs at 128; the
  reordered copy belongs to the layer, 77 MB at full size).

What the CPU has (``cpu_features``) decides the automatic choices.
"""

import copy

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.nn.utils.fusion import fuse_conv_bn_eval
from torchvision.ops.misc import Conv2dNormActivation

from lerobot_rt1.cpu_features import onednn_linear_pays
from lerobot_rt1.film_efficientnet import KerasPaddedConv2d
from lerobot_rt1.transformer import Linear

ONEDNN_LINEAR_MIN_WIDTH = 512
"""The transformer width from which oneDNN's inner product pays: 1.08x ``select_action`` at RT-1's 512, 0.92x
at the CPU-sized configs' 128, on a 2-core Zen 3 (``benchmarks/results/benchmark_cpu_precision_amd_zen3.json``)."""


def resolved(config, name: str) -> bool:
    """The config's option ``name``, ``None`` (automatic) resolved for this CPU and model: on, except the oneDNN
    linear, which is on where the CPU takes it (``onednn_linear_pays``) and the transformer is at least
    ``ONEDNN_LINEAR_MIN_WIDTH`` wide."""
    option = getattr(config, name)
    if option is not None:
        return option
    if name == "cpu_onednn_linear":
        return onednn_linear_pays() and config.dim_model >= ONEDNN_LINEAR_MIN_WIDTH
    return True


# ---- depthwise convolutions ---------------------------------------------------------------------------


class _DepthwiseTapGrad(torch.autograd.Function):
    """A stride-1 depthwise conv whose weight gradient is summed tap by tap: tap (i, j) is
    ``sum_{n, h, w} x_pad[n, c, h + i, w + j] * grad[n, c, h, w]``. Forward and input gradient are oneDNN's."""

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


class CPUDepthwiseConv2d(KerasPaddedConv2d):
    """A depthwise conv (Keras-padded or not) with the CPU kernels of ``float32_under_autocast`` (run in float32
    under CPU autocast, hand a bfloat16 result on) and ``tap_grad`` (stride 1, with gradients, a kernel larger
    than the map: ``_DepthwiseTapGrad``)."""

    def __init__(self, *args, float32_under_autocast: bool = False, tap_grad: bool = False, **kwargs):
        super().__init__(*args, **kwargs)
        self.float32_under_autocast = float32_under_autocast
        self.tap_grad = tap_grad

    def convolve(self, x: Tensor) -> Tensor:
        if self.float32_under_autocast and x.device.type == "cpu" and torch.is_autocast_enabled("cpu"):
            dtype = torch.get_autocast_dtype("cpu")
            with torch.autocast("cpu", enabled=False):
                return self._convolve(x.float()).to(dtype)
        return self._convolve(x)

    def _convolve(self, x: Tensor) -> Tensor:
        overhangs = any(k > size for k, size in zip(self.kernel_size, x.shape[-2:], strict=True))
        if (self.tap_grad and overhangs and x.device.type == "cpu" and torch.is_grad_enabled()
                and self.weight.requires_grad and not torch.is_autocast_enabled("cpu")):
            return _DepthwiseTapGrad.apply(x, self.weight, self.bias, self.padding)
        return super().convolve(x)


def _swap_depthwise_convs(module: nn.Module, float32_under_autocast: bool, tap_grad: bool) -> None:
    """In place, sharing the weights: each depthwise conv that one of the two options concerns becomes a
    ``CPUDepthwiseConv2d`` (5x5 or stride 2: float32 under autocast; stride 1: tap-by-tap weight gradient)."""
    for name, child in module.named_children():
        if not isinstance(child, nn.Conv2d):
            _swap_depthwise_convs(child, float32_under_autocast, tap_grad)
            continue
        if not (child.groups > 1 and child.groups == child.in_channels == child.out_channels):
            continue
        strided = child.stride == (2, 2)
        slow_in_bf16 = float32_under_autocast and (strided or max(child.kernel_size) > 3)
        taps = tap_grad and child.stride == child.dilation == (1, 1) and child.padding_mode == "zeros"
        if not (slow_in_bf16 or taps):
            continue
        conv = CPUDepthwiseConv2d(
            child.in_channels, child.out_channels, child.kernel_size, stride=child.stride, padding=child.padding,
            groups=child.groups, bias=child.bias is not None, device=child.weight.device,
            keras_padding=getattr(child, "keras_padding", False), float32_under_autocast=slow_in_bf16, tap_grad=taps)
        conv.weight, conv.bias = child.weight, child.bias
        setattr(module, name, conv)


# ---- BatchNorm folding ---------------------------------------------------------------------------------


def fold_batchnorm(module: nn.Module) -> nn.Module:
    """In place: every (conv, BatchNorm) pair of torchvision's Conv2dNormActivation becomes one conv."""
    for child in module.modules():
        if isinstance(child, Conv2dNormActivation) and isinstance(child[1], nn.BatchNorm2d):
            child[0] = fuse_conv_bn_eval(child[0].eval(), child[1].eval())
            child[1] = nn.Identity()
    return module.eval()


def _stamp(tensors) -> tuple[tuple[int, int], ...]:
    """(storage address, version) of each tensor: changes when one is updated in place or replaced."""
    return tuple((t.data_ptr(), t._version) for t in tensors)


class FoldedCopies:
    """Copies of modules with their BatchNorms folded, remade whenever a weight or statistic of the originals
    has changed (its storage or version). Held by the module that runs them; ``clear()`` frees them."""

    def __init__(self):
        self._stamp: tuple | None = None
        self._copies: tuple[nn.Module, ...] = ()

    def of(self, *parts: nn.Module) -> tuple[nn.Module, ...]:
        stamp = _stamp(t for part in parts for t in (*part.parameters(), *part.buffers()))
        if stamp != self._stamp:
            self._copies = tuple(fold_batchnorm(copy.deepcopy(part)) for part in parts)
            self._stamp = stamp
        return self._copies

    def clear(self) -> None:
        self._stamp, self._copies = None, ()


# ---- the transformer's linear layers -------------------------------------------------------------------


def _reorder(weight: Tensor, batch_rows: int) -> Tensor:
    """(out, in) float32 -> oneDNN's blocked layout for products of ``batch_rows`` rows."""
    return torch.ops.mkldnn._reorder_linear_weight(weight, batch_rows)


class OneDNNLinear(Linear):
    """The transformer's ``Linear`` whose float32 inference (no autograd, CPU, outside autocast and
    ``torch.compile``) runs oneDNN's inner product on a reordered copy of its weight, made on first use and
    again when the weight changes (its version or storage). The copy is the layer's own, never in its state
    dict; ``.to()`` / ``.train()`` drop it, ``release()`` frees it."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._packed: dict[tuple[int, int], tuple[tuple, Tensor]] = {}

    def release(self) -> None:
        self._packed.clear()

    def __getstate__(self):
        """Copied (``copy.deepcopy``, ``torch.save``) without the reordered weights: oneDNN's opaque tensors
        cannot be."""
        return {**super().__getstate__(), "_packed": {}}

    def train(self, mode: bool = True):
        self.release()
        return super().train(mode)

    def _apply(self, fn, recurse=True):
        self.release()
        return super()._apply(fn, recurse)

    def project(self, x: Tensor, rows: slice = slice(None)) -> Tensor:
        if not (x.device.type == "cpu" and x.dtype == torch.float32 and self.weight.dtype == torch.float32
                and not torch.is_grad_enabled() and not torch.is_autocast_enabled("cpu")
                and not torch.compiler.is_compiling()):
            return super().project(x, rows)
        key = (rows.start or 0, self.out_features if rows.stop is None else rows.stop)
        stamp = _stamp([self.weight])
        made, packed = self._packed.get(key, (None, None))
        if made != stamp:
            packed = _reorder(self.weight.detach()[rows].contiguous(), x.numel() // x.shape[-1])
            self._packed[key] = (stamp, packed)
        bias = None if self.bias is None else self.bias[rows].detach()
        return torch.ops.mkldnn._linear_pointwise(x, packed, bias, "none", [], "")


def speed_up_transformer(module: nn.Module) -> None:
    """In place, sharing the weights: every transformer ``Linear`` in ``module`` becomes a ``OneDNNLinear``."""
    for name, child in module.named_children():
        if type(child) is Linear:
            layer = OneDNNLinear(child.in_features, child.out_features, bias=child.bias is not None,
                                 device=child.weight.device, dtype=child.weight.dtype)
            layer.weight, layer.bias = child.weight, child.bias
            setattr(module, name, layer)
        else:
            speed_up_transformer(child)


def speed_up_encoder(encoder: nn.Module, tap_grad: bool = True, float32_under_autocast: bool = True,
                     fold: bool = True) -> None:
    """In place, sharing the weights: a ``FiLMEfficientNet``'s depthwise convs with the chosen CPU kernels and,
    with ``fold``, BatchNorm-folded copies for its gradient-free evaluation."""
    _swap_depthwise_convs(encoder, float32_under_autocast=float32_under_autocast, tap_grad=tap_grad)
    encoder.folded = FoldedCopies() if fold else None


# ---- all of them ---------------------------------------------------------------------------------------


def apply_cpu_speedups(model: nn.Module, config) -> None:
    """Swap, in ``model`` (an ``RT1``), the modules the config's CPU options (``cpu_*``) concern."""
    speed_up_encoder(model.vision, tap_grad=resolved(config, "cpu_depthwise_tap_grad"),
                     float32_under_autocast=resolved(config, "cpu_float32_depthwise"),
                     fold=resolved(config, "cpu_fold_batchnorm"))
    if resolved(config, "cpu_onednn_linear"):
        speed_up_transformer(model.transformer)
