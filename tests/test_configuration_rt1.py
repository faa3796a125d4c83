import json
from pathlib import Path

import draccus
import pytest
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
    assert (optimizer.type, optimizer.lr, optimizer.eps) == ("adam", 1e-4, 1e-7)
    assert c.pretrained_backbone_weights == "EfficientNet_B3_Weights.IMAGENET1K_V1"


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
