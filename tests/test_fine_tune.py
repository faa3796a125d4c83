"""Fine-tuning a converted Google checkpoint with LeRobot's own commands (``lerobot-train --policy.path``):
on data in the checkpoint's own layout (instruction vectors, 11 actions with the terminate class), resumed;
and onto a robot's layout (6 joints, two cameras, a state, ``task`` strings, 30 fps), where only what
depends on the layout starts fresh. The checkpoint is the parity harness's, converted by the command line."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import lerobot_cli
from safetensors.torch import load_file
from scheduling import preserve_scheduling

from lerobot_rt1 import RT1Config
from lerobot_rt1.fine_tune import POSITION, position_rows
from lerobot_rt1.google.convert import ACTION_NAMES, CAMERA, INSTRUCTION
from lerobot_rt1.modeling_rt1 import RT1Policy

pytestmark = [pytest.mark.filterwarnings("ignore::UserWarning"), pytest.mark.slow]

TERMINATE = ACTION_NAMES.index("terminate_episode")
JOINTS = ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper"]
FRACTAL = ["x", "y", "z", "roll", "pitch", "yaw", "gripper"]
FRACTAL_MAP = {"x": "world_vector.0", "y": "world_vector.1", "z": "world_vector.2", "roll": "rotation_delta.0",
               "pitch": "rotation_delta.1", "yaw": "rotation_delta.2", "gripper": "gripper_closedness_action"}
SMALL = ["--policy.image_size=[64,64]", "--policy.device=cpu", "--policy.push_to_hub=false"]


def _dataset(root: Path, features: dict, frame, fps: int, episodes: int = 2, length: int = 8):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset.create(repo_id=f"local/{root.name}", fps=fps, features=features, root=root,
                                    use_videos=False)
    rng = np.random.default_rng(0)
    for episode in range(episodes):
        for i in range(length):
            dataset.add_frame(frame(rng, episode, i))
        with preserve_scheduling():
            dataset.save_episode()
    with preserve_scheduling():
        dataset.finalize()
    return dataset


def _image(shape=(48, 60, 3)):
    return {"dtype": "image", "shape": shape, "names": ["height", "width", "channels"]}


def checkpoint_layout_dataset(root: Path):
    """The converted policy's own layout at 3 fps: instruction vectors far outside [-1, 1], terminate classes
    0..2 (which MIN_MAX scaling would move)."""
    features = {CAMERA: _image(), INSTRUCTION: {"dtype": "float32", "shape": (512,), "names": None},
                "action": {"dtype": "float32", "shape": (11,), "names": ACTION_NAMES}}
    instructions = np.random.default_rng(1).normal(0, 3, (2, 512)).astype(np.float32)

    def frame(rng, episode, i):
        action = rng.uniform(-0.5, 0.5, 11).astype(np.float32)
        action[TERMINATE] = (episode + i) % 3
        return {CAMERA: rng.integers(0, 255, (48, 60, 3), dtype=np.uint8), INSTRUCTION: instructions[episode],
                "action": action, "task": f"task {episode}"}

    return _dataset(root, features, frame, fps=3)


def robot_dataset(root: Path, names=JOINTS, fps=30):
    """A robot's recording: `front` and `wrist` cameras, a 6-d state, named actions, `task` strings."""
    features = {"observation.images.front": _image(), "observation.images.wrist": _image(),
                "observation.state": {"dtype": "float32", "shape": (6,), "names": JOINTS},
                "action": {"dtype": "float32", "shape": (len(names),), "names": names}}

    def frame(rng, episode, i):
        return {"observation.images.front": rng.integers(0, 255, (48, 60, 3), dtype=np.uint8),
                "observation.images.wrist": rng.integers(0, 255, (48, 60, 3), dtype=np.uint8),
                "observation.state": rng.normal(0, 30, 6).astype(np.float32),
                "action": rng.normal(0, 30, len(names)).astype(np.float32), "task": "pick up the cube"}

    return _dataset(root, features, frame, fps=fps)


def _train(converted: Path, data: Path, out: Path, steps: int, *extra: str) -> str:
    return lerobot_cli("lerobot-train", f"--policy.path={converted}", f"--dataset.repo_id=local/{data.name}",
                       f"--dataset.root={data}", "--dataset.video_backend=pyav", *SMALL, f"--steps={steps}",
                       "--batch_size=2", "--num_workers=0", f"--save_freq={steps}", "--log_freq=1",
                       f"--output_dir={out}", *extra)


def _preprocessed(checkpoint: Path, dataset) -> dict:
    """A training batch of ``dataset`` through the preprocessor saved in ``checkpoint``."""
    from lerobot.policies.factory import make_pre_post_processors

    config = RT1Config.from_pretrained(checkpoint)
    pre, _ = make_pre_post_processors(config, pretrained_path=str(checkpoint))
    rows = [dataset[i] for i in range(4)]
    batch = {k: torch.stack([r[k] for r in rows]) for k in rows[0] if isinstance(rows[0][k], torch.Tensor)}
    batch["task"] = [r["task"] for r in rows]
    return batch, pre(dict(batch))


def test_fine_tune_and_resume_in_the_checkpoints_layout(converted, tmp_path):
    data = tmp_path / "rt1_layout"
    dataset = checkpoint_layout_dataset(data)
    _train(converted, data, tmp_path / "run", 2)
    first = tmp_path / "run/checkpoints/000002/pretrained_model"
    lerobot_cli("lerobot-train", f"--config_path={first / 'train_config.json'}", "--resume=true", "--steps=3",
                "--save_freq=1")
    for checkpoint in (first, tmp_path / "run/checkpoints/000003/pretrained_model"):
        raw, out = _preprocessed(checkpoint, dataset)
        torch.testing.assert_close(out[INSTRUCTION], raw[INSTRUCTION], rtol=0, atol=0)  # the instruction vector
        assert out["action.tokens"][:, TERMINATE].tolist() == raw["action"][:, TERMINATE].long().tolist()
        saved = json.loads((checkpoint / "policy_preprocessor.json").read_text())
        normalizer = next(s for s in saved["steps"] if s.get("registry_name") == "normalizer_processor")
        assert INSTRUCTION not in normalizer["config"]["normalize_observation_keys"]


def test_fine_tune_onto_a_robot_with_other_joints_and_cameras(converted, tmp_path, caplog):
    import logging

    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    data = tmp_path / "so101"
    robot_dataset(data)
    meta = LeRobotDatasetMetadata(f"local/{data.name}", root=data)
    config = PreTrainedConfig.from_pretrained(converted)
    config.pretrained_path = converted
    with caplog.at_level(logging.INFO, logger="lerobot_rt1.fine_tune"):
        policy = make_policy(config, ds_meta=meta)
    line = next(r.getMessage() for r in caplog.records if r.getMessage().startswith("RT-1: fine-tuning"))
    assert "initialised fresh" in line and "observation.images.wrist" in line and "shoulder_pan" in line
    assert any("instruction space" in r.getMessage() for r in caplog.records)  # the packaged encoder, said once
    assert config.pretrained_path is None and config.base_checkpoint == str(converted)
    assert config.instruction_key is None and config.instruction_embedder == "use_multilingual_v3"
    assert config.action_dim == 6 and config.discrete_action_dims == [] and config.action_token_order == []
    assert list(config.image_features) == ["observation.images.front", "observation.images.wrist"]

    # every tensor that does not depend on the layout is the converted one, before any step
    before, after = load_file(converted / "model.safetensors"), policy.state_dict()
    same = [k for k in after if k != POSITION and k in before and before[k].shape == after[k].shape]
    assert len(same) > 700 and all(torch.equal(after[k], before[k]) for k in same)
    saved = RT1Config.from_pretrained(converted)
    rows = position_rows(config, saved, {})
    step, per_camera = config.tokens_per_frame + 6, config.tokens_per_image
    assert len(rows) == saved.n_obs_steps * per_camera  # the front camera's image tokens, every frame
    for new, old in rows.items():
        assert torch.equal(after[POSITION][new], before[POSITION][old])
    fresh = [r for r in range(after[POSITION].shape[0]) if r not in rows]
    assert fresh and all(r % step >= per_camera for r in fresh)  # the wrist camera's and the action slots

    # and LeRobot's own commands train, resume and reload it
    _train(converted, data, tmp_path / "run", 1, "--policy.use_state=true")
    checkpoint = tmp_path / "run/checkpoints/000001/pretrained_model"
    lerobot_cli("lerobot-train", f"--config_path={checkpoint / 'train_config.json'}", "--resume=true", "--steps=2",
                "--save_freq=1")
    final = tmp_path / "run/checkpoints/000002/pretrained_model"
    reloaded = RT1Policy.from_pretrained(final)
    assert reloaded.config.use_state and reloaded.config.base_checkpoint == str(converted)
    # it acts as any RT-1 does, through its own processors (what lerobot-eval and lerobot-rollout load)
    from lerobot.policies.factory import make_pre_post_processors

    pre, post = make_pre_post_processors(reloaded.config, pretrained_path=str(final))
    observation = {"observation.images.front": torch.randint(0, 255, (1, 3, 48, 60), dtype=torch.uint8),
                   "observation.images.wrist": torch.randint(0, 255, (1, 3, 48, 60), dtype=torch.uint8),
                   "observation.state": torch.randn(1, 6), "task": ["pick up the cube"]}
    reloaded.reset()
    action = post(reloaded.select_action(pre(observation)))
    assert action.shape == (1, 6) and torch.isfinite(action).all()
    from lerobot_rt1.model_card import rt1_section

    card = rt1_section(reloaded.config)
    assert f"Fine-tuned from `{converted}`" in card and "initialised fresh" in card


def test_action_name_map_keeps_the_mapped_slots(converted, tmp_path):
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    data = tmp_path / "fractal"
    robot_dataset(data, names=FRACTAL, fps=3)
    meta = LeRobotDatasetMetadata(f"local/{data.name}", root=data)
    saved = RT1Config.from_pretrained(converted)

    config = PreTrainedConfig.from_pretrained(converted)
    config.pretrained_path, config.action_name_map = converted, {**FRACTAL_MAP, "x": "no_such_action"}
    with pytest.raises(ValueError, match="no_such_action"):
        make_policy(config, ds_meta=meta)

    config = PreTrainedConfig.from_pretrained(converted)
    config.pretrained_path, config.action_name_map = converted, FRACTAL_MAP
    policy = make_policy(config, ds_meta=meta)
    # the mapped dims in the checkpoint's token order (world vector, rotation, gripper: the dataset's own here)
    order = [FRACTAL[d] for d in config.action_token_order or range(7)]
    theirs = [saved.action_feature_names[d] for d in saved.action_token_order]
    assert [FRACTAL_MAP[n] for n in order] == [n for n in theirs if n in FRACTAL_MAP.values()]
    before, after = load_file(converted / "model.safetensors")[POSITION], policy.state_dict()[POSITION]
    step_new, step_old = config.tokens_per_frame + 7, saved.tokens_per_frame + 11
    for s, name in enumerate(order):
        old = saved.tokens_per_frame + theirs.index(FRACTAL_MAP[name])
        torch.testing.assert_close(after[step_new + config.tokens_per_frame + s], before[step_old + old])
    assert "x (as world_vector.0)" in " ".join(config.base_kept)


def test_actions_named_as_the_checkpoints_keep_their_slots_without_a_map(converted, tmp_path):
    # the checkpoint's own camera and 11 actions, plus a state: a new layout whose actions all carry over
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    data = tmp_path / "with_state"
    features = {CAMERA: _image(), "observation.state": {"dtype": "float32", "shape": (3,), "names": None},
                "action": {"dtype": "float32", "shape": (11,), "names": ACTION_NAMES}}

    def frame(rng, episode, i):
        action = rng.uniform(-0.5, 0.5, 11).astype(np.float32)
        action[TERMINATE] = i % 3
        return {CAMERA: rng.integers(0, 255, (48, 60, 3), dtype=np.uint8), "action": action,
                "observation.state": rng.normal(0, 1, 3).astype(np.float32), "task": "open the drawer"}

    _dataset(data, features, frame, fps=3, episodes=1, length=4)
    config = PreTrainedConfig.from_pretrained(converted)
    config.pretrained_path = converted
    saved = RT1Config.from_pretrained(converted)
    policy = make_policy(config, ds_meta=LeRobotDatasetMetadata(f"local/{data.name}", root=data))
    assert config.discrete_action_dims == saved.discrete_action_dims  # terminate stays a class
    assert config.action_token_order == saved.action_token_order
    before = load_file(converted / "model.safetensors")[POSITION]
    assert torch.equal(policy.state_dict()[POSITION], before)  # every position row carries over
