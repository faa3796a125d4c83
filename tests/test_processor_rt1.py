import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import tiny_config
from lerobot.processor import PolicyProcessorPipeline
from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action

from lerobot_rt1.instruction_embedding import shared_embedder
from lerobot_rt1.modeling_rt1 import OBS_INSTRUCTION
from lerobot_rt1.processor_rt1 import make_rt1_pre_post_processors

CAM = "observation.images.cam"


def stats(action_dim=3):
    return {
        "action": {"min": np.full(action_dim, -2.0), "max": np.full(action_dim, 4.0),
                   "mean": np.zeros(action_dim), "std": np.ones(action_dim)},
        CAM: {"mean": np.full((3, 1, 1), 0.5), "std": np.full((3, 1, 1), 0.2),
              "min": np.zeros((3, 1, 1)), "max": np.ones((3, 1, 1))},
    }


def train_batch(b=4, t=6, a=3):
    torch.manual_seed(0)
    return {
        CAM: torch.rand(b, t, 3, 48, 64),
        "action": torch.rand(b, t, a) * 6 - 2,
        "action_is_pad": torch.zeros(b, t, dtype=torch.bool),
        "task": ["pick up the can", "", "pick up the can", "open the drawer"],
    }


def test_preprocessor_embeds_task_and_bins_actions():
    pre, post = make_rt1_pre_post_processors(tiny_config(), stats())
    out = pre(train_batch())
    assert out[OBS_INSTRUCTION].shape == (4, 512)
    torch.testing.assert_close(out[OBS_INSTRUCTION][0], out[OBS_INSTRUCTION][2])
    assert not torch.allclose(out[OBS_INSTRUCTION][0], out[OBS_INSTRUCTION][1])
    tokens = out["action.tokens"]
    assert tokens.shape == (4, 6, 3) and tokens.dtype == torch.long
    assert out["action"].dtype == torch.float32  # the float action stays next to the tokens
    torch.testing.assert_close(out[CAM], train_batch()[CAM])  # images: identity (ImageNet inside the model)
    # post: tokens -> bin centres -> unnormalized, within half a bin (6 / 256 / 2) of the input.
    actions = post(tokens[:, -1])
    assert actions.dtype == torch.float32
    assert (actions - train_batch()["action"][:, -1]).abs().max() <= 6 / 256 / 2 + 1e-5


def test_preprocessor_is_a_no_op_for_actions_at_inference():
    pre, _ = make_rt1_pre_post_processors(tiny_config(), stats())
    out = pre({CAM: torch.rand(3, 48, 64), "task": "open the drawer"})  # unbatched env observation
    assert out[CAM].shape == (1, 3, 48, 64) and out[OBS_INSTRUCTION].shape == (1, 512)
    assert "action.tokens" not in out


def test_discrete_dims_bypass_normalization():
    config = tiny_config(action_dim=3, discrete_action_dims=[2], discrete_action_classes=[3])
    s = stats()
    pre, post = make_rt1_pre_post_processors(config, s)
    batch = train_batch()
    batch["action"][..., 2] = torch.randint(0, 3, (4, 6)).float()
    out = pre(batch)
    assert torch.equal(out["action.tokens"][..., 2], batch["action"][..., 2].long())
    assert torch.equal(post(out["action.tokens"][:, -1])[:, 2], batch["action"][:, -1, 2])
    assert s["action"]["min"][2] == -2.0  # the caller's stats are not modified


def test_embedding_cache_and_type_errors():
    embed = shared_embedder()
    a = embed(["open the drawer", "open the drawer", ""])
    assert a.shape == (3, 512) and torch.equal(a[0], a[1])
    np.testing.assert_allclose(a.norm(dim=1).numpy(), 1.0, rtol=1e-4)
    with pytest.raises(TypeError, match="must be a str"):
        embed(["ok", 3])


SCRIPT = """
import json, sys, torch
import lerobot_rt1  # noqa: F401  (a fresh process: registers the steps, as LeRobot's discovery does)
from lerobot.processor import PolicyProcessorPipeline
from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action
path = sys.argv[1]
pre = PolicyProcessorPipeline.from_pretrained(path, config_filename="policy_preprocessor.json")
post = PolicyProcessorPipeline.from_pretrained(
    path, config_filename="policy_postprocessor.json",
    to_transition=policy_action_to_transition, to_output=transition_to_policy_action)
batch = torch.load(path + "/batch.pt")
out = pre(batch)
torch.save({"instruction": out["observation.language.embedding"], "tokens": out["action.tokens"],
            "actions": post(out["action.tokens"][:, -1])}, path + "/out.pt")
"""


def test_processors_save_and_reload_in_a_fresh_process(tmp_path: Path):
    config = tiny_config(discrete_action_dims=[0], discrete_action_classes=[2])
    pre, post = make_rt1_pre_post_processors(config, stats())
    batch = train_batch()
    batch["action"][..., 0] = torch.randint(0, 2, (4, 6)).float()
    pre.save_pretrained(tmp_path)
    post.save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "policy_preprocessor.json").read_text())
    names = [s.get("registry_name") for s in saved["steps"]]
    assert names == ["rename_observations_processor", "rt1_observation_check", "to_batch_processor", "device_processor",
                     "rt1_action_classes", "normalizer_processor", "rt1_image_format", "rt1_instruction_embedding",
                     "rt1_action_tokenizer"]
    saved_post = json.loads((tmp_path / "policy_postprocessor.json").read_text())
    post_names = [s.get("registry_name") for s in saved_post["steps"]]
    assert post_names == ["rt1_action_detokenizer", "unnormalizer_processor", "rt1_action_classes",
                          "device_processor"]
    torch.save(batch, tmp_path / "batch.pt")
    subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path)], check=True)
    reloaded = torch.load(tmp_path / "out.pt")
    out = pre(batch)
    # the sentence encoder's float sums may be ordered differently in another process (thread count)
    torch.testing.assert_close(reloaded["instruction"], out[OBS_INSTRUCTION], rtol=0, atol=1e-5)
    assert torch.equal(reloaded["tokens"], out["action.tokens"])
    assert torch.equal(reloaded["actions"], post(out["action.tokens"][:, -1]))


def test_in_process_reload_roundtrip(tmp_path):
    pre, post = make_rt1_pre_post_processors(tiny_config(), stats())
    post.save_pretrained(tmp_path)
    post2 = PolicyProcessorPipeline.from_pretrained(
        tmp_path, config_filename="policy_postprocessor.json",
        to_transition=policy_action_to_transition, to_output=transition_to_policy_action)
    tokens = torch.randint(0, 256, (5, 3))
    assert torch.equal(post(tokens), post2(tokens))


def test_discrete_classes_survive_statistics_lerobot_train_passes(tmp_path):
    # lerobot-train --policy.path hands the saved normalizer the dataset's statistics for every feature: a
    # class index must still reach the tokenizer as it is, and come back out of the postprocessor as it is;
    # a preprocessor saved before the classes step existed is upgraded by `python -m lerobot_rt1.legacy`
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_rt1.legacy import needs_upgrade, upgrade
    from lerobot_rt1.modeling_rt1 import RT1Policy

    config = tiny_config(action_dim=3, discrete_action_dims=[2], discrete_action_classes=[3])
    stats = {"action": {"min": torch.tensor([-1.0, -1.0, 0.0]), "max": torch.tensor([1.0, 1.0, 2.0])}}
    policy = RT1Policy(config)
    pre, post = make_rt1_pre_post_processors(config, dataset_stats=stats)
    for saved in (policy, pre, post):
        saved.save_pretrained(tmp_path)
    other = {"action": {"min": torch.tensor([-2.0, -2.0, -5.0]), "max": torch.tensor([2.0, 2.0, 5.0])}}
    overrides = dict(preprocessor_overrides={"normalizer_processor": {"stats": other}},
                     postprocessor_overrides={"unnormalizer_processor": {"stats": other}})
    pre, post = make_pre_post_processors(config, pretrained_path=str(tmp_path), **overrides)
    action = torch.tensor([[0.5, -0.5, 2.0], [0.0, 0.25, 0.0]])
    batch = pre({"observation.images.cam": torch.rand(2, 3, 48, 64), "action": action, "task": ["a", "b"]})
    assert batch["action.tokens"][:, 2].tolist() == [2, 0]
    assert post(batch["action.tokens"])[:, 2].tolist() == [2.0, 0.0]
    # the files of an earlier version: no classes steps; the upgrade puts them back
    for name in ("policy_preprocessor.json", "policy_postprocessor.json"):
        saved = json.loads((tmp_path / name).read_text())
        saved["steps"] = [s for s in saved["steps"] if s.get("registry_name") != "rt1_action_classes"]
        (tmp_path / name).write_text(json.dumps(saved))
    old, _ = make_pre_post_processors(config, pretrained_path=str(tmp_path), **overrides)
    with pytest.raises(ValueError, match="python -m lerobot_rt1.legacy"):
        old({"observation.images.cam": torch.rand(2, 3, 48, 64), "action": action, "task": ["a", "b"]})
    assert needs_upgrade(tmp_path)
    assert upgrade(tmp_path) == ["policy_preprocessor.json", "policy_postprocessor.json"]
    pre, post = make_pre_post_processors(config, pretrained_path=str(tmp_path), **overrides)
    batch = pre({"observation.images.cam": torch.rand(2, 3, 48, 64), "action": action, "task": ["a", "b"]})
    assert batch["action.tokens"][:, 2].tolist() == [2, 0] and post(batch["action.tokens"])[:, 2].tolist() == [2, 0]
    assert not needs_upgrade(tmp_path)
