"""What this CPU has, as far as RT-1's speed on it goes: native bfloat16 (``use_amp``) and whether oneDNN's
inner product beats MKL's sgemm (``cpu_speed``'s automatic ``cpu_onednn_linear``). Read once, when first asked."""

import functools
import logging
import platform

import torch

logger = logging.getLogger(__name__)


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


@functools.cache
def cpu_has_fast_bfloat16() -> bool:
    """True where this CPU computes bfloat16 natively (AVX-512 BF16 or AMX on x86, BF16 on Arm); elsewhere
    oneDNN emulates it and autocast is several times slower than float32."""
    if platform.machine().lower() in ("x86_64", "amd64", "i386", "i686"):
        return bool(torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())
    return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())


@functools.cache
def say_amp_falls_back_to_float32() -> None:
    logger.warning("RT-1: use_amp=true, but this CPU has no native bfloat16 (AVX-512 BF16 / AMX), where autocast "
                   "is several times slower than float32: training and acting in float32.")


@functools.cache
def onednn_linear_pays() -> bool:
    """Whether this CPU's float32 inference is faster through oneDNN's inner product: an AMD CPU, or torch's
    CPU capability AVX2 (Intel's AVX-512 and AMX CPUs keep MKL; ARM was not measured)."""
    capability = torch.backends.cpu.get_cpu_capability()
    if not capability.startswith("AVX"):
        return False
    fits = capability == "AVX2" or "AMD" in _cpu_vendor()
    return (fits and torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_linear_pointwise")
            and hasattr(torch.ops.mkldnn, "_reorder_linear_weight"))


def _cpu_vendor() -> str:
    """``AuthenticAMD``, ``GenuineIntel``, ... (elsewhere than Linux, the platform's processor string)."""
    return cpuinfo("vendor_id") or platform.processor()
