"""Seeded random weights for the official RT-1 network in which nothing is trivial: FiLM kernels not zero,
batch-norm gains, shifts and statistics not 1 / 0, LayerNorm gains not 1, the input normalisation not
ImageNet's exactly. numpy only: the TensorFlow harness (``run_official.py``) and the PyTorch test make the
same arrays from the same names, shapes and seed.

Batch-norm moving statistics are the exception: random ones would let the image signal vanish or explode
through 26 blocks, so the harness measures them on its frames, layer by layer, and keeps them in
``official_bn_stats.npz``; ``random_weights`` leaves them out (``needs_statistics``).
"""

from __future__ import annotations

import hashlib

import numpy as np


def needs_statistics(name: str) -> bool:
    return name.endswith(("/moving_mean", "/moving_variance"))


def _rng(name: str, seed: int) -> np.random.Generator:
    digest = hashlib.sha256(f"{seed}:{name}".encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:8], "little"))


def random_weight(name: str, shape: tuple[int, ...], seed: int = 0) -> np.ndarray:
    """The value of the official variable ``name`` (``agent/_actor_network/...``) of ``shape``."""
    rng = _rng(name, seed)
    leaf = name.rsplit("/", 1)[-1]
    if name.endswith("layer_with_weights-0/mean"):  # the input Normalization: near ImageNet's
        return (np.array([0.485, 0.456, 0.406]) + rng.uniform(-0.03, 0.03, 3)).astype(np.float32)
    if name.endswith("layer_with_weights-0/variance"):
        return ((np.array([0.229, 0.224, 0.225]) * rng.uniform(0.9, 1.1, 3)) ** 2).astype(np.float32)
    if name.endswith("layer_with_weights-0/count"):
        return np.array(1_281_167, dtype=np.int64)
    if leaf == "gamma":
        return rng.uniform(0.6, 1.4, shape).astype(np.float32)
    if leaf == "beta":
        return rng.normal(0.0, 0.1, shape).astype(np.float32)
    if leaf == "bias":
        return rng.normal(0.0, 0.05, shape).astype(np.float32)
    if name.endswith("_position_emb/kernel"):  # a table of position embeddings (a Dense over one-hot positions)
        return rng.normal(0.0, 1.0, shape).astype(np.float32)
    if leaf in ("kernel", "depthwise_kernel"):
        if "_projection_" in name:  # FiLM: x * (1 + mult(c)) + add(c) with a unit-norm c
            return rng.normal(0.0, 0.2, shape).astype(np.float32)  # mult(c), add(c) ~ N(0, 0.2^2)
        if leaf == "depthwise_kernel":
            fan_in = shape[0] * shape[1]
        elif len(shape) == 4:  # conv HWIO
            fan_in = shape[0] * shape[1] * shape[2]
        elif len(shape) == 3 and name.endswith("_output_dense/kernel"):  # (H, Dh, D)
            fan_in = shape[0] * shape[1]
        else:  # dense (in, out) or attention (D, H, Dh)
            fan_in = shape[0]
        return rng.normal(0.0, np.sqrt(1.0 / fan_in), shape).astype(np.float32)
    return rng.normal(0.0, 0.05, shape).astype(np.float32)


def random_weights(shapes: dict[str, tuple[int, ...]], seed: int = 0) -> dict[str, np.ndarray]:
    """``random_weight`` of every name in ``shapes`` but the batch-norm statistics."""
    return {name: random_weight(name, tuple(shape), seed) for name, shape in shapes.items()
            if not needs_statistics(name)}
