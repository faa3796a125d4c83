import copy
import dataclasses
import json
from pathlib import Path

import draccus
import pytest
import torch
from helpers import tiny_config
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.train import TrainPipelineConfig
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_rt1 import RT1Config

CONFIGS = sorted((Path(__file__).parents[1] / "configs").glob("*.json"))


def test_defaults_are_rt1():
    c = RT1Config()
    assert (c.n_obs_steps, c.image_size, c.vision_backbone, c.num_image_tokens) == (6, (300, 300), "efficientnet_b3", 8)
    assert (c.num_layers, c.num_heads, c.head_dim, c.dim_model, c.dropout) == (8, 8, 128, 512, 0.1)
    assert (c.feed_forward, c.num_bins, c.autoregressive, c.use_state) == ("linear", 256, False, False)
    assert c.observation_delta_indices == c.action_delta_indices == [-5, -4, -3, -2, -1, 0]
    assert c.reward_delta_indices is None
    optimizer = c.get_optimizer_preset()
    assert (optimizer.type, optimizer.lr, optimizer.eps, optimizer.fused) == ("rt1_adam", 1e-4, 1e-7, None)
    assert c.pretrained_backbone_weights == "EfficientNet_B3_Weights.IMAGENET1K_V1"


def test_fused_adam_preset_matches_torch_default():
    # the preset chooses fused Adam by itself on CPU floats, the same updates as torch's default
    # (for-loop) Adam up to rounding; fused=False forces that default
    torch.manual_seed(0)
    models = [torch.nn.Sequential(torch.nn.Linear(8, 16), torch.nn.LayerNorm(16), torch.nn.Linear(16, 4))]
    models.append(copy.deepcopy(models[0]))
    preset = tiny_config(optimizer_lr=1e-2).get_optimizer_preset()
    plain = copy.deepcopy(preset)
    plain.fused = False
    optimizers = [preset.build(models[0].parameters()), plain.build(models[1].parameters())]
    assert optimizers[0].defaults["fused"] is True and not optimizers[1].defaults["fused"]
    param_groups = [{"params": list(models[0][0].parameters())}, {"params": list(models[0][2].parameters())}]
    assert preset.build(param_groups).defaults["fused"] is True  # parameter groups too
    x, start = torch.randn(32, 8), copy.deepcopy(models[0])
    for _ in range(20):
        for model, optimizer in zip(models, optimizers, strict=True):
            model(x).square().mean().backward()
            optimizer.step()
            optimizer.zero_grad()
    for a, b in zip(models[0].parameters(), models[1].parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    assert (models[0][0].weight - start[0].weight).abs().max() > 0.05  # 20 steps of lr 1e-2 moved it


def test_validate_features_errors_name_what_is_wrong():
    no_camera = tiny_config()
    no_camera.input_features = {"observation.state": PolicyFeature(FeatureType.STATE, (2,))}
    with pytest.raises(ValueError, match="at least one camera.*observation.state"):
        no_camera.validate_features()
    no_action = tiny_config()
    no_action.output_features = {}
    with pytest.raises(ValueError, match="`action` output feature"):
        no_action.validate_features()
    with pytest.raises(ValueError, match="`instruction_key` 'observation.use'"):
        tiny_config(instruction_key="observation.use").validate_features()
    with pytest.raises(ValueError, match="use_state=True.*observation.state"):
        tiny_config(use_state=True).validate_features()
    with pytest.raises(ValueError, match="outside the 3-d action"):
        tiny_config(discrete_action_dims=[3], discrete_action_classes=[2]).validate_features()
    with pytest.raises(ValueError, match="RGB"):
        tiny_config(image_shape=(1, 48, 64)).validate_features()


def test_bad_field_values_fail_at_construction():
    with pytest.raises(ValueError, match="feed_forward"):
        RT1Config(feed_forward="relu")
    with pytest.raises(ValueError, match="action_binning"):
        RT1Config(action_binning="quantile")
    with pytest.raises(ValueError, match="same length"):
        RT1Config(discrete_action_dims=[0], discrete_action_classes=[])
    with pytest.raises(ValueError, match="EfficientNet"):
        RT1Config(vision_backbone="resnet18")


def test_fields_are_the_model_and_its_recipe():
    names = {f.name for f in dataclasses.fields(RT1Config)}
    assert {"compile_model", "compile_backend", "random_shift", "optimizer_lr", "num_bins",
            "action_feature_names"} <= names
    assert not names & {"use_compile", "cpu_keep_freed_memory", "optimizer_fused", "action_names"}
    # the CPU speed-ups are named options, all automatic (None) by default
    speedups = {name for name in names if name.startswith("cpu_")}
    assert speedups == {"cpu_depthwise_tap_grad", "cpu_float32_depthwise", "cpu_fold_batchnorm", "cpu_onednn_linear"}
    assert all(getattr(RT1Config(), name) is None for name in speedups)


def test_config_json_round_trip(tmp_path):
    config = tiny_config(discrete_action_dims=[1], discrete_action_classes=[3], feed_forward="swiglu")
    config.save_pretrained(tmp_path)
    loaded = PreTrainedConfig.from_pretrained(tmp_path)
    assert isinstance(loaded, RT1Config) and loaded.discrete_actions == {1: 3} and loaded.image_size == (64, 64)
    assert json.loads((tmp_path / "config.json").read_text())["type"] == "rt1"


@pytest.mark.parametrize("path", CONFIGS, ids=[p.name for p in CONFIGS])
def test_shipped_train_configs_parse(path):
    cfg = draccus.parse(TrainPipelineConfig, config_path=str(path), args=[])
    assert cfg.policy.type == "rt1" and isinstance(cfg.policy, RT1Config)


def test_learning_rate_schedules():
    # RT-1 trains at a constant rate; `cosine` warms up, decays along a half cosine, then holds the floor
    import math

    from lerobot.optim.schedulers import LRSchedulerConfig

    assert RT1Config().get_scheduler_preset() is None

    def rates(config, num_training_steps, steps=8):
        optimizer = config.get_optimizer_preset().build(torch.nn.Linear(2, 2).parameters())
        scheduler = config.get_scheduler_preset().build(optimizer, num_training_steps)
        out = []
        for _ in range(steps):
            out.append(optimizer.param_groups[0]["lr"])
            optimizer.step()
            scheduler.step()
        return out

    cosine = dict(optimizer_lr=1e-3, optimizer_schedule="cosine", scheduler_warmup_steps=2,
                  scheduler_final_lr_ratio=0.1)
    expected = [1e-3 * f for f in (0.5, 1.0, 1.0, 0.1 + 0.45 * (1 + math.cos(math.pi / 4)), 0.55,
                                   0.1 + 0.45 * (1 - math.cos(math.pi / 4)), 0.1, 0.1)]
    fixed = tiny_config(**cosine, scheduler_decay_steps=4)
    assert rates(fixed, 1000) == pytest.approx(expected)  # a fixed decay length ignores the run's length
    assert rates(tiny_config(**cosine), 6) == pytest.approx(expected)  # None: the rest of a 6-step run
    warmed = tiny_config(optimizer_lr=1e-3, scheduler_warmup_steps=2)  # constant, after a warm-up
    assert rates(warmed, 100, 4) == pytest.approx([5e-4, 1e-3, 1e-3, 1e-3])
    # the preset is what lerobot-train saves in train_config.json and reads back when it resumes
    preset = fixed.get_scheduler_preset()
    assert preset.type == "rt1_cosine_decay"
    assert draccus.decode(LRSchedulerConfig, {"type": preset.type, **draccus.encode(preset)}) == preset
    for bad in ({"optimizer_schedule": "linear"}, {"scheduler_warmup_steps": -1}, {"scheduler_decay_steps": 0},
                {"scheduler_final_lr_ratio": 1.5}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            tiny_config(**bad)
