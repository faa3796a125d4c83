"""Odd inputs give correct behaviour or a clear error naming the key/shape/file, never a silent wrong action."""

import gc
import json
import re
import resource
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import tiny_config

from lerobot_rt1 import RT1Policy
from lerobot_rt1.modeling_rt1 import OBS_INSTRUCTION
from lerobot_rt1.processor_rt1 import make_rt1_pre_post_processors

CAM = "observation.images.cam"


def stats(action_dim=3):
    return {"action": {"min": np.full(action_dim, -1.0), "max": np.full(action_dim, 1.0)}}


def obs(frame, instruction=None):
    return {CAM: frame, OBS_INSTRUCTION: torch.zeros(frame.shape[0], 512) if instruction is None else instruction}


@pytest.fixture(scope="module")
def policy():
    return RT1Policy(tiny_config()).eval()


@pytest.mark.parametrize("hw", [(96, 96), (480, 640), (48, 64), (20, 30)])
def test_frames_of_any_size_or_aspect_are_resized(policy, hw):
    policy.reset()
    action = policy.select_action(obs(torch.rand(2, 3, *hw)))
    assert action.shape == (2, 3) and action.dtype == torch.long


def test_uint8_and_channel_last_frames_are_handled_by_the_preprocessor(policy):
    pre, _ = make_rt1_pre_post_processors(policy.config, dataset_stats=stats())
    frame = torch.rand(1, 3, 48, 64)
    as_uint8 = (frame * 255).round().byte()

    def act(image):
        policy.reset()
        return policy.select_action(pre({CAM: image, "task": ["push the block"]}))

    reference = act(as_uint8.float() / 255)
    assert torch.equal(act(as_uint8), reference)
    assert torch.equal(act(as_uint8.permute(0, 2, 3, 1)), reference)  # HWC, uint8
    assert torch.equal(act(as_uint8[0].permute(1, 2, 0)), reference)  # one unbatched HWC frame
    with pytest.raises(ValueError, match=r"`observation.images.cam` must have 3 \(RGB\) channels"):
        pre({CAM: torch.rand(1, 4, 48, 64), "task": ["x"]})
    with pytest.raises(TypeError, match="float in \\[0, 1\\] or uint8, got torch.int32"):
        pre({CAM: torch.zeros(1, 3, 48, 64, dtype=torch.int32), "task": ["x"]})
    # the policy itself names what it expects, and where the conversion lives
    with pytest.raises(ValueError, match=r"must be float \(B, 3, H, W\).*preprocessor converts"):
        policy.select_action(obs(as_uint8))
    with pytest.raises(ValueError, match=r"must be float \(B, 3, H, W\)"):
        policy.select_action(obs(torch.rand(3, 48, 64)))


def test_missing_camera_is_named(policy):
    with pytest.raises(KeyError, match="observation.images.cam"):
        other = {"observation.images.other": torch.rand(1, 3, 48, 64), OBS_INSTRUCTION: torch.zeros(1, 512)}
        policy.select_action(other)


def test_nan_or_inf_observation_is_an_error_not_an_action(policy):
    frame = torch.rand(1, 3, 48, 64)
    frame[0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN/inf.*observation.images.cam"):
        policy.select_action(obs(frame))
    with pytest.raises(ValueError, match="instruction"):
        policy.select_action(obs(torch.rand(1, 3, 48, 64), torch.full((1, 512), float("inf"))))


def test_nan_in_dataset_actions_names_episode_and_frame():
    pre, _ = make_rt1_pre_post_processors(tiny_config(), stats())
    action = torch.zeros(3, 6, 3)
    action[1, 2, 0] = float("nan")
    batch = {CAM: torch.rand(3, 6, 3, 48, 64), "action": action, "task": ["a", "b", "c"],
             "episode_index": torch.tensor([4, 7, 9]), "index": torch.tensor([40, 71, 90])}
    with pytest.raises(ValueError, match="batch item 1 episode_index=7 index=71"):
        pre(batch)


def test_out_of_range_actions_are_clipped_and_counted():
    config = tiny_config()
    pre, _ = make_rt1_pre_post_processors(config, stats())
    action = torch.zeros(2, 6, 3)
    action[0, 0, 0], action[1, 5, 2] = 3.0, -7.0
    out = pre({CAM: torch.rand(2, 6, 3, 48, 64), "action": action, "task": ["", ""]})
    assert out["action.tokens"][0, 0, 0] == 255 and out["action.tokens"][1, 5, 2] == 0
    out["action_is_pad"] = torch.zeros(2, 6, dtype=torch.bool)
    _, info = RT1Policy(config).forward(out)
    assert info["clipped"] == 2.0


def test_task_strings_empty_missing_or_wrong_type():
    pre, _ = make_rt1_pre_post_processors(tiny_config(), stats())
    frame = {CAM: torch.rand(2, 3, 48, 64)}
    empty = pre({**frame, "task": ["", ""]})[OBS_INSTRUCTION]
    missing = pre(dict(frame))[OBS_INSTRUCTION]
    assert torch.equal(empty, missing) and empty.shape == (2, 512)
    with pytest.raises(TypeError, match="must be a str"):
        pre({**frame, "task": [3, 4]})
    with pytest.raises(TypeError, match="`task` must be a str or a list"):
        pre({**frame, "task": 5})
    with pytest.raises(ValueError, match="3 strings for a batch of 2"):
        pre({**frame, "task": ["a", "b", "c"]})


def test_short_history_is_padded_as_the_dataset_does(policy):
    torch.manual_seed(0)
    frames = torch.rand(2, 2, 3, 48, 64)  # an episode's first two frames
    instruction = torch.randn(2, 512)
    short = policy.predict_action_chunk({CAM: frames, OBS_INSTRUCTION: instruction})
    padded = frames[:, [0, 0, 0, 0, 0, 1]]  # the dataset repeats the first frame
    assert torch.equal(short, policy.predict_action_chunk({CAM: padded, OBS_INSTRUCTION: instruction}))
    batch = {CAM: frames, OBS_INSTRUCTION: instruction, "action.tokens": torch.randint(0, 256, (2, 2, 3)),
             "action_is_pad": torch.zeros(2, 2, dtype=torch.bool)}
    full = {CAM: padded, OBS_INSTRUCTION: instruction, "action.tokens": batch["action.tokens"][:, [0, 0, 0, 0, 0, 1]],
            "action_is_pad": torch.tensor([[True] * 5 + [False]] * 2)}
    full["action_is_pad"][:, 4] = False  # frame 0 itself is real
    torch.testing.assert_close(policy.forward(batch)[0], policy.forward(full)[0])


def live_tensors() -> int:
    gc.collect()
    return sum(issubclass(type(o), torch.Tensor) for o in gc.get_objects())  # type(): no lazy attribute access


def current_rss_bytes() -> int:
    return int(Path("/proc/self/statm").read_text().split()[1]) * resource.getpagesize()


def test_memory_stays_flat_over_a_long_rollout():
    # No growing history: after a warm-up, 1,000 more steps leave exactly as many live tensors (any
    # tensor kept per step, however small, is counted) and the resident set within 8 MB (a leak outside
    # Python objects of >= 8 KB a step shows).
    config = tiny_config(image_shape=(3, 32, 32), image_size=(32, 32), num_layers=1, dim_model=32, head_dim=16)
    policy = RT1Policy(config).eval()
    frame = obs(torch.rand(1, 3, 32, 32))
    policy.reset()
    with torch.inference_mode():
        for _ in range(200):
            policy.select_action(frame)
        tensors, rss = live_tensors(), current_rss_bytes()
        shape = policy.history.tokens.shape
        for _ in range(1000):
            policy.select_action(frame)
        assert live_tensors() <= tensors  # (one kept a step would be 1,000 more; gc may free older ones)
        assert current_rss_bytes() - rss < 8 * 2**20
    assert policy.history.tokens.shape == shape == (1, 6, 4, 32)


# ---- checkpoints -----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    root = tmp_path_factory.mktemp("ckpt")
    policy = RT1Policy(tiny_config())
    policy.save_pretrained(root / "good")
    return root


def copy_checkpoint(checkpoint: Path, tmp_path: Path) -> Path:
    target = tmp_path / "ckpt"
    shutil.copytree(checkpoint / "good", target)
    return target


def test_unknown_config_field_is_named(checkpoint, tmp_path):
    path = copy_checkpoint(checkpoint, tmp_path)
    config = json.loads((path / "config.json").read_text())
    config["not_an_rt1_field"] = 1
    (path / "config.json").write_text(json.dumps(config))
    with pytest.raises(Exception, match="not_an_rt1_field"):
        RT1Policy.from_pretrained(path)


def test_truncated_weights_file_is_named(checkpoint, tmp_path):
    path = copy_checkpoint(checkpoint, tmp_path)
    weights = path / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[: weights.stat().st_size // 2])
    with pytest.raises(ValueError, match=re.escape(str(weights))):
        RT1Policy.from_pretrained(path)


def test_missing_unexpected_and_misshaped_weights_are_named(checkpoint, tmp_path):
    from safetensors.torch import load_file, save_file

    path = copy_checkpoint(checkpoint, tmp_path)
    state = load_file(path / "model.safetensors")
    state.pop("model.transformer.head.weight")
    state["model.extra.weight"] = torch.zeros(2)
    state["model.token_learner.norm.weight"] = torch.zeros(7)
    save_file(state, path / "model.safetensors")
    with pytest.raises(ValueError) as error:
        RT1Policy.from_pretrained(path)
    message = str(error.value)
    assert "model.transformer.head.weight" in message and "model.extra.weight" in message
    assert "size mismatch for model.token_learner.norm.weight" in message and str(path) in message


def test_env_action_dim_mismatch_fails_before_the_first_step(checkpoint):
    config = tiny_config(action_dim=14)  # what lerobot-eval builds from an env with 14-d actions
    with pytest.raises(ValueError, match="trained for a 3-d `action`.*14-d"):
        RT1Policy.from_pretrained(checkpoint / "good", config=config)


def test_loading_never_downloads_backbone_weights(checkpoint, tmp_path, monkeypatch):
    path = copy_checkpoint(checkpoint, tmp_path)
    config = json.loads((path / "config.json").read_text())
    config["pretrained_backbone_weights"] = "EfficientNet_B0_Weights.IMAGENET1K_V1"
    (path / "config.json").write_text(json.dumps(config))

    def no_download(*args, **kwargs):
        raise ConnectionError("a download was attempted")

    # the name torchvision's weights enums call, so that the guard is seen to intercept a download
    monkeypatch.setattr("torchvision.models._api.load_state_dict_from_url", no_download)
    with pytest.raises(Exception, match="a download was attempted"):
        RT1Policy(tiny_config(pretrained_backbone_weights="EfficientNet_B0_Weights.IMAGENET1K_V1"))
    policy = RT1Policy.from_pretrained(path)
    assert policy.config.pretrained_backbone_weights == "EfficientNet_B0_Weights.IMAGENET1K_V1"


def test_no_pickle_loading_in_the_package():
    # one exception: the policy server reads the robot client's policy instructions as LeRobot's own server
    # does (its async-inference protocol pickles a RemotePolicyConfig), to see whether they ask for RT-1
    package = Path(__file__).parents[1].joinpath("lerobot_rt1")
    for path in package.rglob("*.py"):
        source = path.read_text()
        assert "torch.load(" not in source, path
        loads = re.findall(r"\bpickle\.loads?\(|\bimport pickle\b|from pickle import", source)
        if path.name == "policy_server.py":
            assert loads == ["import pickle", "pickle.loads("] and "pickle.loads(request.data)" in source
        else:
            assert not loads, path


# Determinism of lerobot-train (same seed, resume) is checked in tests/test_end_to_end.py.
