"""Mixed precision (bf16 autocast through LeRobot's use_amp) and torch.compile."""

from __future__ import annotations

import json
import logging

import pytest
import torch
from helpers import TINY, tiny_config

from lerobot_rt1 import RT1Config, RT1Policy
from lerobot_rt1 import benchmark as bench
from lerobot_rt1.film_efficientnet import FiLMEfficientNet, RT1Conv2d
from lerobot_rt1.modeling_rt1 import OBS_INSTRUCTION

HW = (48, 64)


def test_dtype_follows_use_amp_and_is_not_a_field(tmp_path):
    assert RT1Config(device="cpu").dtype == "float32"
    config = RT1Config(device="cpu", use_amp=True)
    assert config.dtype == "bfloat16"  # lerobot-train reads `dtype` to pick Accelerate's mixed precision
    config._save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "config.json").read_text())
    assert "dtype" not in saved and saved["use_amp"] is True and saved["use_compile"] is False


def test_slow_bf16_depthwise_convs_run_in_float32_under_cpu_autocast():
    encoder = FiLMEfficientNet("efficientnet_b0", image_size=(64, 64)).eval()
    flagged = [m for m in encoder.modules() if isinstance(m, RT1Conv2d) and m.float32_on_cpu_autocast]
    assert flagged and all(m.groups == m.in_channels > 1 for m in flagged)
    assert all(m.stride == (2, 2) or max(m.kernel_size) > 3 for m in flagged)
    depthwise = [m for m in encoder.modules() if isinstance(m, torch.nn.Conv2d) and m.groups > 1]
    kept = [m for m in depthwise if not getattr(m, "float32_on_cpu_autocast", False)]
    assert kept and all(max(m.kernel_size) == 3 and m.stride == (1, 1) for m in kept)
    conv = flagged[0]
    x = torch.randn(2, conv.in_channels, 9, 9)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = conv(x.bfloat16())
    assert out.dtype == torch.bfloat16  # the next layer gets what autocast would give it
    torch.testing.assert_close(out.float(), conv(x.bfloat16().float()), atol=0.02, rtol=0.02)


def test_bf16_loss_curve_tracks_fp32():
    config = tiny_config(image_shape=(3, *HW), optimizer_lr=1e-3)
    curves = bench._loss_curve_match(config, batch_size=4, steps=12, device="cpu", hw=HW)
    for name in ("fp32", "bf16_amp"):
        assert curves[name][-1] < curves[name][0] - 0.5, curves  # both learn the fixed batch
    assert curves["max_relative_gap"] < 0.02, curves


def test_use_amp_without_autocast_says_so_once(caplog):
    config = tiny_config(image_shape=(3, *HW), use_amp=True)
    step, _ = bench._train_setup(config, 2, "cpu", HW)
    step()  # under autocast, as lerobot-train runs it: no warning
    policy = RT1Policy(config)
    batch = {bench.CAM: torch.rand(2, config.n_obs_steps, 3, *HW), OBS_INSTRUCTION: torch.randn(2, 512),
             "action.tokens": torch.randint(0, 256, (2, config.n_obs_steps, 3))}
    with caplog.at_level(logging.WARNING):
        policy.forward(batch)
        policy.forward(batch)
    warnings = [r for r in caplog.records if "without autocast" in r.getMessage()]
    assert len(warnings) == 1


def _compile_counters() -> tuple[int, int]:
    from torch._dynamo.utils import counters

    return sum(counters["stats"].values()), sum(counters["graph_break"].values())


def test_compiled_policy_trains_and_acts_without_recompiling():
    torch._dynamo.reset()
    config = tiny_config(image_shape=(3, *HW), use_compile=True, compile_backend="aot_eager")
    step, policy = bench._train_setup(config, 2, "cpu", HW)
    eager_names = set(RT1Policy(tiny_config(image_shape=(3, *HW))).state_dict())
    assert set(policy.state_dict()) == eager_names  # checkpoints stay loadable either way
    frame = {bench.CAM: torch.rand(1, 3, *HW), OBS_INSTRUCTION: torch.randn(1, 512)}
    losses = [step() for _ in range(2)]
    policy.eval()
    with torch.inference_mode():
        policy.reset()
        for _ in range(2):
            policy.select_action(frame)
    warm = _compile_counters()
    policy.train()
    losses += [step() for _ in range(3)]
    policy.eval()
    with torch.inference_mode():
        for _ in range(3):
            policy.select_action(frame)
    assert _compile_counters() == warm, "compiled again after warm-up (a recompile or graph break per step)"
    assert losses[-1] < losses[0]


def test_benchmark_times_compilation_in_new_processes_sharing_one_cache():
    tiny = {k: v for k, v in TINY.items() if k not in ("device", "pretrained_backbone_weights")}
    overrides = {**tiny, "image_size": HW, "compile_backend": "eager"}
    rows = bench._compile_cache_compare("cpu", overrides, 3, batch_size=2, steps=1)
    assert set(rows) == {"batch_size", "empty_cache", "warm_cache", "cache_mb"} and rows["batch_size"] == 2
    for name in ("empty_cache", "warm_cache"):
        assert rows[name]["first_step_s"] > 0 and rows[name]["step_ms"] > 0
    table = bench.markdown_table({"machine": {"device": "cpu", "name": "x", "torch_threads": 1, "torch": "t"},
                                  "train_metaworld_cpu": {"batch_size": 2, "compile_cache": rows,
                                                          "loss_curve": {"max_relative_gap": 0.0},
                                                          "phases_fp32_ms": dict.fromkeys(
                                                              ["data_loading", "preprocessor", "forward",
                                                               "backward", "optimizer"], 1.0),
                                                          "profile_fp32": {"share_by_operator": {}},
                                                          "profile_bf16_amp": {"share_by_operator": {}}},
                                  "peak_memory": {"rss_mb": 1.0}, "params": {"total": 1}})
    assert f"{rows['empty_cache']['first_step_s']} / {rows['warm_cache']['first_step_s']} s" in table


def test_benchmark_child_failure_shows_its_traceback():
    code = "import json, sys; print('noise'); print(json.dumps({'n': int(sys.argv[1])}))"
    assert bench._child_json(code, "3") == {"n": 3}  # the last line of its output
    with pytest.raises(RuntimeError, match=r"(?s)status 1:.*ValueError: no such config field 'width'"):
        bench._child_json("raise ValueError(\"no such config field 'width'\")")


@pytest.mark.parametrize("amp", [False, True])
def test_benchmark_training_rows_run(amp):
    config = tiny_config(image_shape=(3, *HW), use_amp=amp)
    rows = bench._train_compare({"a": config, "b": bench._copy(config, dropout=0.0)}, 2, 2, "cpu", HW)
    assert rows["a"]["speedup"] == 1.0 and rows["b"]["step_ms"] > 0
    profile = bench._profile_step(config, 2, "cpu", HW)
    assert abs(sum(profile["share_by_operator"].values()) - 1) < 0.01
    assert profile["share_by_operator"]["depthwise conv"] > 0


def test_benchmark_phases_and_agreement_run():
    config = tiny_config(image_shape=(3, *HW))
    phases = bench._phases(config, 2, 2, "cpu", HW)
    assert set(phases) == {"data_loading", "preprocessor", "forward", "backward", "optimizer"}
    assert all(v > 0 for v in phases.values())
    policy = RT1Policy(config).eval()
    agreement = bench._agreement(policy, 8, "cpu", HW)
    assert 0.0 <= agreement["token_agreement"] <= 1.0 and agreement["bf16"]["p50_ms"] > 0
