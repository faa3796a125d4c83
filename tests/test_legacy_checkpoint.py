"""A checkpoint written by lerobot_policy_rt1 0.1 (commit 6f84f8e, whose config had fields since renamed or
dropped and whose preprocessor had no frame formatting or observation check) loads with
``RT1Policy.from_pretrained`` and acts exactly as that code did; after ``python -m lerobot_rt1.legacy`` it takes
and refuses what a new checkpoint does, and its run resumes with ``lerobot-train``."""

import json
import logging
import re
import sys
from pathlib import Path

import pytest
from helpers import lerobot_cli, make_dataset

sys.path.insert(0, str(Path(__file__).parent / "legacy"))
from make_checkpoint import act  # noqa: E402
from slim import materialize  # noqa: E402

LEGACY = Path(__file__).parent / "legacy/checkpoint_6f84f8e"


@pytest.fixture
def legacy_run(tmp_path, monkeypatch):
    """The slimmed run rebuilt as ``<tmp>/run/checkpoints/000002``, ``last`` pointing at it. Its saved
    ``use_compile: true`` compiles the model when it is built, with its saved ``compile_backend: aot_eager``
    (tracing only, quick)."""
    checkpoints = tmp_path / "run/checkpoints"
    checkpoints.mkdir(parents=True)
    materialize(LEGACY, checkpoints / "000002")
    (checkpoints / "last").symlink_to("000002")
    return tmp_path


def test_saved_config_has_the_fields_of_that_version():
    saved = json.loads((LEGACY / "pretrained_model/config.json").read_text())
    assert {"use_compile", "compile_backend", "cpu_keep_freed_memory", "cpu_depthwise_tap_grad",
            "optimizer_fused"} <= set(saved)
    assert saved["use_compile"] is True and "compile_model" not in saved


def assert_acts_as_recorded(got: dict, expected: dict) -> None:
    """Logits within float32 rounding of the earlier code's, and its tokens, except where its two best
    logits were closer than that (then either is the argmax), and so its actions."""
    import torch

    logits, recorded = torch.tensor(got["logits"]), torch.tensor(expected["logits"])
    torch.testing.assert_close(logits, recorded, atol=1e-4, rtol=0)
    tokens, recorded_tokens = torch.tensor(got["tokens"]), torch.tensor(expected["tokens"])
    flipped = tokens != recorded_tokens
    top2 = recorded.topk(2, dim=-1).values
    assert ((top2[..., 0] - top2[..., 1]) < 1e-4)[flipped].all(), "a token flipped where the logits did not tie"
    if not flipped.any():
        assert got["actions"] == expected["actions"]


def test_legacy_checkpoint_acts_as_that_code_did(legacy_run):
    import torch

    from lerobot_rt1 import RT1Policy

    checkpoint = legacy_run / "run/checkpoints/000002/pretrained_model"
    expected = json.loads((LEGACY / "expected_actions.json").read_text())
    # a model that answers its input: the recorded logits move with every frame, the state and the task
    recorded = torch.tensor(expected["logits"])  # (steps, B, A, V), B = the two tasks
    assert (recorded[1:] - recorded[:-1]).abs().amax() > 1e-2  # other frames and states, step to step
    assert (recorded[:, 0] - recorded[:, 1]).abs().amax() > 1e-2  # the other task (and state) in the batch
    assert len({tuple(map(tuple, step)) for step in expected["tokens"]}) > 2
    assert_acts_as_recorded(act(checkpoint), expected)
    config = RT1Policy.from_pretrained(checkpoint).config
    assert config.compile_model is True and not hasattr(config, "cpu_keep_freed_memory")  # use_compile: true


def test_from_pretrained_names_the_upgrade(legacy_run, caplog):
    from lerobot_rt1 import RT1Policy

    checkpoint = legacy_run / "run/checkpoints/000002/pretrained_model"
    with caplog.at_level(logging.WARNING):
        RT1Policy.from_pretrained(checkpoint)
    assert f"python -m lerobot_rt1.legacy {checkpoint}" in caplog.text


def test_upgraded_legacy_checkpoint_takes_and_refuses_what_a_new_one_does(legacy_run):
    import torch
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_rt1 import RT1Policy
    from lerobot_rt1.legacy import needs_upgrade, upgrade

    checkpoint = legacy_run / "run/checkpoints/000002/pretrained_model"
    before = act(checkpoint)
    assert needs_upgrade(checkpoint)
    assert sorted(upgrade(checkpoint)) == ["config.json", "policy_preprocessor.json", "train_config.json"]
    assert not needs_upgrade(checkpoint) and upgrade(checkpoint) == []
    assert act(checkpoint) == before  # the same logits and actions as before the upgrade
    policy = RT1Policy.from_pretrained(checkpoint).eval()
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    frame = torch.rand(48, 64, 3)
    as_float = {"observation.images.cam": frame.permute(2, 0, 1), "observation.state": torch.zeros(2), "task": "x"}
    as_uint8 = {**as_float, "observation.images.cam": (frame * 255).round().to(torch.uint8)}  # channel-last too
    as_float["observation.images.cam"] = (frame * 255).round().permute(2, 0, 1) / 255
    logits = []
    for observation in (as_float, as_uint8):
        policy.reset()
        logits.append(policy.step_logits(pre(observation)))
    torch.testing.assert_close(logits[0], logits[1], atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match=r"`observation.state` has 3 values; the policy was trained with 2"):
        pre({**as_float, "observation.state": torch.zeros(3)})
    with pytest.raises(KeyError, match=r"trained with cameras \['observation.images.cam'\]"):
        pre({"observation.images.other": frame, "observation.state": torch.zeros(2), "task": "x"})


@pytest.mark.slow
def test_legacy_run_resumes_with_lerobot_train(legacy_run):
    from lerobot_rt1.legacy import upgrade

    upgrade(legacy_run / "run/checkpoints/000002/pretrained_model")  # LeRobot's loaders read today's fields
    make_dataset(legacy_run / "ds", n_episodes=3, episode_length=8)  # the run's dataset, made again
    train_config = legacy_run / "run/checkpoints/000002/pretrained_model/train_config.json"
    cfg = json.loads(train_config.read_text())
    cfg["dataset"]["root"], cfg["output_dir"] = str(legacy_run / "ds"), str(legacy_run / "run")
    train_config.write_text(json.dumps(cfg))
    log = lerobot_cli("lerobot-train", f"--config_path={train_config}", "--resume=true", "--steps=3")
    assert re.findall(r"step:(\d+) smpl", log) == ["3"]  # continued at step 3, from the restored state
    saved = json.loads((legacy_run / "run/checkpoints/000003/pretrained_model/config.json").read_text())
    assert saved["compile_model"] is True and "cpu_keep_freed_memory" not in saved
    assert json.loads((legacy_run / "run/checkpoints/000003/pretrained_model/train_config.json").read_text())[
        "optimizer"]["type"] == "rt1_adam"


def test_policy_fields_stay_command_line_options(legacy_run, tmp_path):
    # upgrading saved configs must not turn the policy into one opaque value for draccus: --policy.<field>
    # still parses, for a new run and over a saved checkpoint (lerobot-eval --policy.path=... --policy.x=...)
    import draccus
    from lerobot.configs.train import TrainPipelineConfig

    from lerobot_rt1 import RT1Config

    checkpoint = legacy_run / "run/checkpoints/000002/pretrained_model"
    config = RT1Config.from_pretrained(checkpoint, cli_overrides=["--use_amp=true", "--dropout=0.0"])
    assert (config.use_amp, config.dropout, config.compile_model) == (True, 0.0, True)
    train = draccus.parse(TrainPipelineConfig, args=["--policy.type=rt1", "--policy.use_amp=true",
                                                     "--policy.num_layers=3", "--dataset.repo_id=x/y"])
    assert (train.policy.use_amp, train.policy.num_layers) == (True, 3)
