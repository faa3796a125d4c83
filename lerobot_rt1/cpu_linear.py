"""The transformer's linear layers on AMD and AVX2 CPUs: oneDNN's inner product for inference.

torch's ``nn.Linear`` runs MKL's sgemm on the CPU. On AMD CPUs (AVX2-only EPYCs and laptops, and
AVX-512 Zen 4 alike) and on CPUs whose widest vector unit is AVX2, MKL reaches a fraction of the
machine's speed at RT-1's shapes (90-114 rows x 512 -> 3072 for q/k/v, batch 1); oneDNN's inner
product on a weight reordered once into its blocked layout does the same product faster
(``docs/performance.md``). ``RT1Linear`` is an ``nn.Linear`` (same parameters, same state dict) that
takes that path when it pays and changes nothing anywhere else:

- only without autograd (``torch.no_grad`` / ``inference_mode``: the policy's ``select_action``), on
  the CPU, in float32, outside autocast and ``torch.compile``, and only on an AMD CPU or where torch's
  CPU capability is AVX2 (Intel's AVX-512 and AMX CPUs, and CUDA, keep ``nn.Linear``);
- the reordered weight is made on first use and again whenever the weight changes (an optimizer step,
  ``load_state_dict``); it lives in a cache keyed by the parameter, not in the module or its state dict,
  and goes with the parameter (a second copy of the transformer's weights while a policy acts: 77 MB
  at full size);
- no global setting of torch, MKL or oneDNN is touched.

The result is the same product up to float32 rounding (the tests compare logits and tokens).
"""

from __future__ import annotations

import functools
import platform
import weakref

import torch
import torch.nn.functional as F
from torch import Tensor, nn

# id(weight parameter) -> {(first row, last row): ((weight version, data address), reordered weight)}; an
# entry goes when its parameter does
_REORDERED: dict[int, dict[tuple[int, int], tuple[tuple[int, int], Tensor]]] = {}


def cpuinfo(field: str) -> str | None:
    """The first ``field`` line of Linux's ``/proc/cpuinfo`` (``vendor_id``, ``model name``, ``flags``), or None."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.split(":", 1)[0].strip() == field:
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def _cpu_vendor() -> str:
    """``AuthenticAMD``, ``GenuineIntel``, ... (elsewhere than Linux, the platform's processor string)."""
    return cpuinfo("vendor_id") or platform.processor()


@functools.cache
def onednn_linear_pays() -> bool:
    """Whether this CPU's float32 inference takes oneDNN's inner product: an AMD CPU, or torch's CPU
    capability AVX2 (read once, when first needed)."""
    capability = torch.backends.cpu.get_cpu_capability()
    if not capability.startswith("AVX"):  # (ARM, or no AVX2: not measured)
        return False
    fits = capability == "AVX2" or "AMD" in _cpu_vendor()
    return (fits and torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_linear_pointwise")
            and hasattr(torch.ops.mkldnn, "_reorder_linear_weight"))


def _takes_onednn(x: Tensor, weight: Tensor) -> bool:
    return (x.device.type == "cpu" and x.dtype == torch.float32 and weight.dtype == torch.float32
            and not torch.is_grad_enabled() and not torch.is_autocast_enabled("cpu")
            and not torch.compiler.is_compiling() and onednn_linear_pays())


def _reorder(weight: Tensor, batch_rows: int) -> Tensor:
    """(out, in) float32 -> oneDNN's blocked layout for products of ``batch_rows`` rows."""
    return torch.ops.mkldnn._reorder_linear_weight(weight, batch_rows)


def _reordered(weight: Tensor, rows: slice, batch_rows: int) -> Tensor:
    """``weight[rows]`` in oneDNN's blocked layout, made again when ``weight`` has changed."""
    cache = _REORDERED.get(id(weight))
    if cache is None:
        cache = _REORDERED[id(weight)] = {}
        weakref.finalize(weight, _REORDERED.pop, id(weight), None)
    key = (rows.start or 0, weight.shape[0] if rows.stop is None else rows.stop)
    stamp = (weight._version, weight.data_ptr())  # changed in place, or replaced (``module.to``, ``.data``)
    made, packed = cache.get(key, (None, None))
    if made != stamp:
        packed = _reorder(weight.detach()[rows].contiguous(), batch_rows)
        cache[key] = (stamp, packed)
    return packed


class RT1Linear(nn.Linear):
    """``nn.Linear`` that runs oneDNN's inner product for float32 CPU inference on AMD and AVX2 CPUs (see module)."""

    def forward(self, x: Tensor) -> Tensor:
        """(..., in_features) -> (..., out_features)."""
        return self.project(x)

    def project(self, x: Tensor, rows: slice = slice(None)) -> Tensor:
        """x (..., in_features) through the output rows ``rows`` of the layer: (..., len(rows))."""
        bias = None if self.bias is None else self.bias[rows]
        if not _takes_onednn(x, self.weight):
            return F.linear(x, self.weight[rows], bias)
        packed = _reordered(self.weight, rows, x.numel() // x.shape[-1])
        return torch.ops.mkldnn._linear_pointwise(x, packed, None if bias is None else bias.detach(), "none", [], "")
