"""Keep a saved checkpoint small enough to commit: the large tensors of its ``.safetensors`` files are
replaced by their shape, dtype, mean and std, and rebuilt from a fixed seed when the checkpoint is
used. A rebuilt checkpoint is the same every time, so the actions recorded from it by an earlier
commit's code can be compared with today's."""

from __future__ import annotations

import json
import shutil
import zlib
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

LARGE = 256  # tensors with more elements than this are rebuilt, smaller ones are kept as they are
SIDECAR = ".large.json"


def _rebuild(key: str, spec: dict) -> torch.Tensor:
    generator = torch.Generator().manual_seed(zlib.crc32(key.encode()))
    dtype = getattr(torch, spec["dtype"])
    values = spec["mean"] + spec["std"] * torch.randn(spec["shape"], generator=generator, dtype=torch.float64)
    if "running_var" in key or "exp_avg_sq" in key:
        values = values.abs()  # variances stay variances
    return values.to(dtype)


def slim(checkpoint: Path, out: Path) -> None:
    """Copy ``checkpoint`` to ``out``, every large float tensor replaced by its description."""
    shutil.copytree(checkpoint, out, symlinks=True)
    for file in out.rglob("*.safetensors"):
        tensors = load_file(file)
        large = {k: v for k, v in tensors.items() if v.numel() > LARGE and v.is_floating_point()}
        if not large:
            continue
        specs = {k: {"shape": list(v.shape), "dtype": str(v.dtype).removeprefix("torch."),
                     "mean": v.double().mean().item(), "std": v.double().std().item()} for k, v in large.items()}
        save_file({k: v for k, v in tensors.items() if k not in large}, file)
        file.with_name(file.name + SIDECAR).write_text(json.dumps(specs, indent=1, sort_keys=True) + "\n")


def materialize(slimmed: Path, out: Path) -> Path:
    """Copy a ``slim`` checkpoint to ``out`` with its large tensors rebuilt (the same every time)."""
    shutil.copytree(slimmed, out, symlinks=True, ignore=shutil.ignore_patterns(f"*{SIDECAR}"))
    for sidecar in slimmed.rglob(f"*{SIDECAR}"):
        file = out / sidecar.relative_to(slimmed).parent / sidecar.name.removesuffix(SIDECAR)
        tensors = load_file(file)
        tensors.update({k: _rebuild(k, spec) for k, spec in json.loads(sidecar.read_text()).items()})
        save_file(tensors, file)
    return out
