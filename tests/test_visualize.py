"""The visualizer and the model card, on a checkpoint saved the way lerobot-train saves one."""

from __future__ import annotations

import json

import pytest
from helpers import TASKS, make_dataset, tiny_config

from lerobot_rt1 import RT1Policy, make_rt1_pre_post_processors
from lerobot_rt1.model_card import differences_from_default, write_model_card
from lerobot_rt1.visualize import visualize


def save_checkpoint(directory, config, dataset):
    policy = RT1Policy(config, dataset_meta=dataset.meta)
    pre, post = make_rt1_pre_post_processors(config, dataset_stats=dataset.meta.stats)
    policy.save_pretrained(directory)
    pre.save_pretrained(directory)
    post.save_pretrained(directory)
    return directory


@pytest.fixture(scope="module")
def checkpoint_and_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("vis")
    dataset = make_dataset(root / "ds", n_episodes=2, episode_length=7, state_dim=None)
    ckpt = save_checkpoint(root / "checkpoints/000007/pretrained_model", tiny_config(image_shape=(3, 48, 64)), dataset)
    return ckpt, root / "ds"


def test_visualize_writes_pictures_and_instruction_change(checkpoint_and_dataset, tmp_path):
    checkpoint, dataset = checkpoint_and_dataset
    written = visualize(checkpoint, dataset, tmp_path / "vis", episode=1, instruction=TASKS[0], frames=3,
                        video=True, progress=False)
    for name in ("attention", "actions", "instruction", "instruction_actions"):
        assert written[name].suffix == ".png" and written[name].stat().st_size > 5_000, name
    assert written["video"].stat().st_size > 1_000
    summary = json.loads(written["summary"].read_text())
    assert summary["episode"] == 1 and summary["frames"] == 7
    assert summary["instruction"] == TASKS[1]  # episode 1's own task
    assert summary["other_instruction"] == TASKS[0]


def test_visualize_names_a_mismatch(checkpoint_and_dataset, tmp_path):
    _, dataset_root = checkpoint_and_dataset
    other = make_dataset(tmp_path / "ds4", n_episodes=1, episode_length=4, action_dim=4, state_dim=None)
    wrong_action = save_checkpoint(tmp_path / "a4", tiny_config(image_shape=(3, 48, 64), action_dim=4), other)
    with pytest.raises(ValueError, match=r"4-d action.*shape \(3,\)"):
        visualize(wrong_action, dataset_root, tmp_path / "out", progress=False)
    two = make_dataset(tmp_path / "ds2", n_episodes=1, episode_length=4, state_dim=None,
                       cameras=("observation.images.left", "observation.images.right"))
    two_cams = save_checkpoint(tmp_path / "c2", tiny_config(cameras=("observation.images.left",
                                                                     "observation.images.right"),
                                                            image_shape=(3, 48, 64)), two)
    with pytest.raises(KeyError, match=r"trained with cameras \['observation.images.left', 'observation.images.right'\]"
                       r"; the observation has \['observation.images.cam'\]"):  # the preprocessor's check
        visualize(two_cams, dataset_root, tmp_path / "out", progress=False)
    with pytest.raises(ValueError, match="out of range"):
        visualize(two_cams, two.root, tmp_path / "out", episode=5, progress=False)


def test_model_card_command_writes_the_card(checkpoint_and_dataset, tmp_path):
    import shutil

    checkpoint = shutil.copytree(checkpoint_and_dataset[0], tmp_path / "pretrained_model")
    (checkpoint / "train_config.json").write_text(json.dumps({"dataset": {"repo_id": "local/rt1_test"}}))
    eval_info = tmp_path / "eval_info.json"
    eval_info.write_text(json.dumps({"overall": {"pc_success": 80.0, "n_episodes": 10, "avg_sum_reward": 3.5}}))
    write_model_card(checkpoint, eval_info, env="pusht")
    card = (checkpoint / "README.md").read_text()
    from huggingface_hub import ModelCard

    data = ModelCard.load(checkpoint / "README.md").data  # huggingface_hub's own metadata, read back
    assert (data.license, data.library_name, data.pipeline_tag, data.datasets) == (
        "apache-2.0", "lerobot", "robotics", ["local/rt1_test"])
    assert {"robotics", "lerobot", "rt1"} <= set(data.tags)
    result = data.eval_results[0]
    assert (result.dataset_name, result.metric_value) == ("pusht", 80.0)
    assert "arXiv:2212.06817" in card and "Brohan" in card and "pip install -e ." in card
    assert "pip install lerobot_policy_rt1" not in card  # (not a published package)
    assert "| `vision_backbone` | efficientnet_b0 | efficientnet_b3 |" in card
    assert "`lerobot-eval` in `pusht`: success 80.0% over 10 episodes" in card
    reloaded = RT1Policy.from_pretrained(checkpoint)  # the card does not get in the way of loading
    assert differences_from_default(reloaded.config) == differences_from_default(tiny_config(image_shape=(3, 48, 64)))


def test_push_to_hub_card_is_lerobots_with_rt1s_section(checkpoint_and_dataset, monkeypatch):
    from types import SimpleNamespace

    from huggingface_hub import ModelCard

    monkeypatch.setattr(ModelCard, "validate", lambda self, *a, **k: None)  # (asks the Hub; offline here)
    checkpoint, _ = checkpoint_and_dataset
    policy = RT1Policy.from_pretrained(checkpoint)
    cfg = SimpleNamespace(steps=5, batch_size=2, seed=1, optimizer=None)
    text = str(policy.generate_model_card("you/data", "rt1", None, None, cfg=cfg))
    assert "datasets: you/data" in text and "library_name: lerobot" in text  # LeRobot's card data
    assert "## RT-1" in text and "arXiv:2212.06817" in text and "| `vision_backbone` | efficientnet_b0 |" in text


def test_step_logits_argmax_is_select_action(checkpoint_and_dataset):
    import torch

    from lerobot_rt1.modeling_rt1 import OBS_INSTRUCTION

    checkpoint, _ = checkpoint_and_dataset
    policy = RT1Policy.from_pretrained(checkpoint).eval()
    frames = [{"observation.images.cam": torch.rand(2, 3, 48, 64), OBS_INSTRUCTION: torch.randn(2, 512)}
              for _ in range(3)]
    policy.reset()
    tokens = [policy.select_action(f) for f in frames]
    policy.reset()
    logits = [policy.step_logits(f) for f in frames]
    for t, lg in zip(tokens, logits, strict=True):
        assert lg.shape == (2, 3, 256) and torch.equal(lg.argmax(-1), t)


def test_command_lines_meet_bad_arguments_with_one_line(checkpoint_and_dataset, tmp_path, monkeypatch, capsys):
    import sys

    from lerobot_rt1 import legacy, model_card
    from lerobot_rt1 import visualize as visualize_module

    checkpoint, dataset = checkpoint_and_dataset
    cases = [
        (visualize_module, ["--checkpoint", "/nonexistent", "--dataset-root", str(dataset), "--out", "o"],
         "/nonexistent: no such folder"),
        (visualize_module, ["--checkpoint", str(checkpoint), "--dataset-root", str(tmp_path), "--out", "o"],
         "is not a LeRobotDataset folder"),
        (visualize_module, ["--checkpoint", str(checkpoint), "--dataset-root", str(dataset), "--out",
                            str(tmp_path / "o"), "--episode", "9"], "--episode 9 is out of range"),
        (model_card, ["--checkpoint", "/nonexistent"], "/nonexistent: no such folder"),
        (model_card, ["--checkpoint", str(checkpoint), "--eval-info", str(tmp_path / "none.json")], "no such file"),
        (legacy, ["/nonexistent"], "No config.json in /nonexistent"),
        (legacy, [str(dataset)], f"No config.json in {dataset}"),
    ]
    for module, args, message in cases:
        monkeypatch.setattr(sys, "argv", [module.__name__, *args])
        capsys.readouterr()
        with pytest.raises(SystemExit) as exit_:
            module.main()
        err = capsys.readouterr().err
        assert exit_.value.code == 2 and err.count("\n") == 1 and ": error: " in err and message in err, err
