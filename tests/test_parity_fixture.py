"""The official network's recorded rollout (``tests/parity/``): its weights are reproducible without
TensorFlow (numpy draws plus the measured batch-norm statistics cover rt1main's layout exactly), nothing
in them is trivial, and the recorded tokens move with the frames."""

import json
import sys
from pathlib import Path

import numpy as np

from lerobot_rt1.google.checkpoint import read_index

PARITY = Path(__file__).parent / "parity"
sys.path.insert(0, str(PARITY))
from weights import needs_statistics, random_weights  # noqa: E402

NET = "agent/_actor_network/"


def official_weights() -> tuple[dict[str, np.ndarray], dict[str, tuple[int, ...]]]:
    """What the harness wrote into its checkpoint, rebuilt from the released layout, the seed and the
    committed statistics."""
    shapes = {k: e.shape for k, e in read_index(Path(__file__).parent / "fixtures/rt1_tf_index/rt1main.index").items()
              if k.startswith(NET)}
    recorded = np.load(PARITY / "official_rollout.npz")
    statistics = {k.removeprefix("statistics/"): recorded[k] for k in recorded.files if k.startswith("statistics/")}
    return {**random_weights(shapes, seed=0), **statistics}, shapes


def test_weights_cover_the_released_layout_and_nothing_is_trivial():
    weights, shapes = official_weights()
    assert set(weights) == set(shapes) and len(weights) == 732
    assert all(tuple(np.shape(weights[k])) == tuple(shapes[k]) for k in shapes)
    assert sum(1 for k in shapes if needs_statistics(k)) == 156
    for key, value in weights.items():
        leaf = key.rsplit("/", 1)[-1]
        if "_projection_" in key and leaf == "kernel":
            assert np.abs(value).mean() > 0.1, key  # FiLM responds to the instruction
        if leaf == "gamma":
            assert np.abs(value - 1).mean() > 0.1, key  # batch-norm and LayerNorm gains
        if leaf == "moving_variance":
            assert np.abs(value - 1).mean() > 1e-3 and value.min() > 0, key
        if leaf == "moving_mean":
            assert np.abs(value).mean() > 1e-4, key


def test_recorded_rollout_moves_with_its_frames():
    rollout = json.loads((PARITY / "official_rollout.json").read_text())
    logits = np.load(PARITY / "official_rollout.npz")["logits"]
    tokens = np.array([step["tokens"] for step in rollout["rollout"]])
    assert logits.shape == (rollout["steps"], 11, 256) and rollout["steps"] >= 10
    np.testing.assert_array_equal(logits.argmax(-1), tokens)
    assert len({tuple(t) for t in tokens}) >= 8 and len(set(tokens.ravel())) > 11
    assert np.abs(np.diff(logits, axis=0)).max() > 0.1
    assert rollout["action_order"][0] == "terminate_episode"
