"""The config fields a converted Google checkpoint uses, on small policies: a history that grows from the first
frame, action tokens in another order than the action's dims, the official decoding of a discrete dim, the
encoder's input normalisation and BatchNorm epsilon, a token width apart from the transformer's, and the
TF-Hub instruction embedder (with a stand-in TensorFlow)."""

import sys
import types

import numpy as np
import pytest
import torch
from helpers import tiny_config
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.utils.constants import ACTION, ACTION_TOKENS

from lerobot_rt1 import RT1Policy
from lerobot_rt1.action_tokenizer import ActionTokenizer
from lerobot_rt1.history import FrameHistory
from lerobot_rt1.modeling_rt1 import OBS_INSTRUCTION

CAM = "observation.images.cam"


def _batch(b=2, t=None, seed=0):
    g = torch.Generator().manual_seed(seed)
    shape = (b, 3, 48, 64) if t is None else (b, t, 3, 48, 64)
    return {CAM: torch.rand(shape, generator=g), OBS_INSTRUCTION: torch.randn(b, 512, generator=g)}


def test_a_growing_history_holds_only_the_frames_seen():
    history = FrameHistory(length=3, stride=2, grow=True)
    frames = [torch.full((1, 1, 1, 1), float(i)) for i in range(7)]
    seen = [history.push(f).flatten().tolist() for f in frames]
    assert seen == [[0], [1], [0, 2], [1, 3], [0, 2, 4], [1, 3, 5], [2, 4, 6]]
    padded = FrameHistory(length=3, stride=2)
    assert [padded.push(f).flatten().tolist() for f in frames][:3] == [[0, 0, 0], [0, 0, 1], [0, 0, 2]]


def test_a_growing_history_acts_as_the_shorter_window():
    """At step t < T the policy acts from the t + 1 frames seen, as a window of those frames alone."""
    torch.manual_seed(0)
    policy = RT1Policy(tiny_config(history_warmup="grow", n_obs_steps=3)).eval()
    frames = [_batch(b=1, seed=s) for s in range(2)]
    policy.reset()
    for frame in frames:
        logits = policy.step_logits({**frame, OBS_INSTRUCTION: frames[0][OBS_INSTRUCTION]})
    window = {CAM: torch.stack([f[CAM] for f in frames], dim=1), OBS_INSTRUCTION: frames[0][OBS_INSTRUCTION]}
    with torch.no_grad():
        tokens = policy.model.encode_frames(*policy._inputs(window, time_axis=True))
        expected = policy._valid_only(policy.model.decode(tokens, last_frame_only=True)[:, -1])
    torch.testing.assert_close(logits, expected, atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="history_warmup='repeat_first'"):
        tiny_config(history_warmup="grow", autoregressive=True)


def test_action_tokens_in_another_order_than_the_dims():
    torch.manual_seed(0)
    order = [2, 0, 1]  # token 0 predicts dim 2, token 1 dim 0, token 2 dim 1
    policy = RT1Policy(tiny_config(action_token_order=order)).eval()
    batch = _batch(t=6)
    targets = torch.randint(0, 256, (2, 6, 3))
    loss, _ = policy.forward({**batch, ACTION_TOKENS: targets, f"{ACTION}_is_pad": torch.zeros(2, 6, dtype=torch.bool)})
    with torch.no_grad():
        logits = policy.model.encode_frames(*policy._inputs(batch, time_axis=True))
        logits = policy.model.decode(logits)  # (B, T, A, V), token order
    expected = torch.nn.functional.cross_entropy(logits.flatten(0, 2), targets[..., order].flatten())
    torch.testing.assert_close(loss, expected, atol=1e-5, rtol=0)
    tokens = policy.predict_action_chunk(batch)[:, 0]  # action-dim order
    assert torch.equal(tokens[:, order], logits[:, -1].argmax(-1))
    with pytest.raises(ValueError, match="permutation"):
        tiny_config(action_token_order=[0, 0, 1]).validate_features()


def test_official_discrete_decoding_reads_a_stray_token_as_class_zero():
    official = ActionTokenizer(2, 256, {1: 3}, "rt1_official", "rt1_official")
    values = official.detokenize(torch.tensor([[255, 249], [0, 2]]))
    assert values.tolist() == [[1.0, 0.0], [-1.0, 2.0]]
    with pytest.raises(ValueError, match="Discrete action dim 1 got token 249"):
        ActionTokenizer(2, 256, {1: 3}).detokenize(torch.tensor([[255, 249]]))
    policy = RT1Policy(tiny_config(discrete_action_dims=[2], discrete_action_classes=[3],
                                   discrete_action_decoding="rt1_official"))
    assert bool(policy.valid_tokens.all())  # the argmax runs over every token
    assert not bool(RT1Policy(tiny_config(discrete_action_dims=[2], discrete_action_classes=[3])).valid_tokens.all())


def test_encoder_normalisation_and_batch_norm_eps():
    policy = RT1Policy(tiny_config(image_mean=(0.5, 0.4, 0.3), image_std=(0.1, 0.2, 0.3), batch_norm_eps=1e-3))
    vision = policy.model.vision
    assert vision.mean.flatten().tolist() == pytest.approx([0.5, 0.4, 0.3])
    assert vision.std.flatten().tolist() == pytest.approx([0.1, 0.2, 0.3])
    norms = [m for m in vision.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert norms and all(m.eps == 1e-3 for m in norms)
    assert all(m.eps == 1e-5 for m in RT1Policy(tiny_config()).model.vision.modules()
               if isinstance(m, torch.nn.BatchNorm2d))
    with pytest.raises(ValueError, match="image_std"):
        tiny_config(image_std=(0.1, 0.0, 0.3))


def test_image_tokens_narrower_than_the_transformer():
    policy = RT1Policy(tiny_config(image_token_dim=32)).eval()
    assert policy.model.vision.proj.out_channels == 32
    assert policy.model.transformer.token_proj.weight.shape == (64, 32)
    assert policy.predict_action_chunk(_batch(t=6)).shape == (2, 1, 3)


class _StandInEncoder:
    """A TF-Hub sentence encoder's call: strings in, (B, 512) vectors out (a hash of each string)."""

    def __call__(self, texts):
        return np.stack([np.random.default_rng(sum(map(ord, t))).standard_normal(512) for t in texts])


@pytest.fixture
def stand_in_tensorflow(monkeypatch, tmp_path):
    loaded = []
    tf = types.SimpleNamespace(constant=lambda texts: list(texts),
                               saved_model=types.SimpleNamespace(load=lambda p: loaded.append(p) or _StandInEncoder()))
    monkeypatch.setitem(sys.modules, "tensorflow", tf)
    folder = tmp_path / "universal-sentence-encoder-large_5"
    folder.mkdir()
    return folder, loaded


def _vector_policy(**kw):
    config = tiny_config(instruction_key="observation.natural_language_embedding", instruction_embedder="tfhub", **kw)
    config.input_features["observation.natural_language_embedding"] = PolicyFeature(FeatureType.LANGUAGE, (512,))
    return config


def test_tfhub_embedder_fills_the_instruction_vectors(stand_in_tensorflow):
    from lerobot_rt1.processor_rt1 import make_rt1_pre_post_processors

    folder, loaded = stand_in_tensorflow
    config = _vector_policy(instruction_embedder_path=str(folder))
    preprocessor, _ = make_rt1_pre_post_processors(config, dataset_stats=None)
    frame = torch.rand(3, 48, 64)
    out = preprocessor({CAM: frame, "task": "pick the coke can"})
    expected = _StandInEncoder()(["pick the coke can"])
    np.testing.assert_allclose(out["observation.natural_language_embedding"][0].numpy(), expected[0], rtol=1e-6)
    assert loaded == [str(folder)]
    given = torch.ones(512)
    out = preprocessor({CAM: frame, "observation.natural_language_embedding": given, "task": "ignored"})
    assert torch.equal(out["observation.natural_language_embedding"].flatten(), given)  # precomputed vectors kept
    RT1Policy(config).eval().select_action(preprocessor({CAM: frame, "task": "open the drawer"}))


def test_a_task_string_without_an_embedder_folder_is_a_clear_error():
    from lerobot_rt1.processor_rt1 import make_rt1_pre_post_processors

    preprocessor, _ = make_rt1_pre_post_processors(_vector_policy(), dataset_stats=None)
    with pytest.raises(ValueError, match="instruction-embedder-path"):
        preprocessor({CAM: torch.rand(3, 48, 64), "task": "pick the coke can"})
    policy = RT1Policy(_vector_policy())
    with pytest.raises(KeyError, match="instruction-embedder-path DIR"):
        policy.select_action({CAM: torch.rand(1, 3, 48, 64)})
