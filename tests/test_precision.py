"""Mixed precision (bf16 autocast through LeRobot's use_amp) and torch.compile."""

import json
import logging
import sys
from pathlib import Path

import pytest
import torch
from helpers import tiny_config

from lerobot_rt1 import RT1Config, RT1Policy, cpu_features
from lerobot_rt1.cpu_speed import CPUDepthwiseConv2d, speed_up_encoder
from lerobot_rt1.film_efficientnet import FiLMEfficientNet
from lerobot_rt1.modeling_rt1 import OBS_INSTRUCTION

sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
import benchmark as bench  # noqa: E402  (its training step: autocast, clipping, the preset's Adam)

HW = (48, 64)


@pytest.fixture
def bf16_cpu(monkeypatch):
    """Pretend this CPU has native bfloat16 or not (``cpu_has_fast_bfloat16`` is cached per process)."""

    def set_fast(fast: bool) -> None:
        monkeypatch.setattr("lerobot_rt1.configuration_rt1.cpu_has_fast_bfloat16", lambda: fast)
        cpu_features.say_amp_falls_back_to_float32.cache_clear()

    yield set_fast
    cpu_features.say_amp_falls_back_to_float32.cache_clear()


@pytest.mark.parametrize("machine, avx512_bf16, amx, mkldnn_bf16, fast", [
    ("x86_64", False, False, True, False),  # AVX2 only (oneDNN emulates bfloat16 there, so it says True)
    ("x86_64", True, False, False, True),  # AVX-512 BF16
    ("AMD64", False, True, False, True),  # AMX
    ("aarch64", False, False, True, True),  # Arm with BF16
    ("arm64", False, False, False, False),  # Arm without
])
def test_cpu_bfloat16_detector_reads_torchs_capability_checks(monkeypatch, machine, avx512_bf16, amx, mkldnn_bf16,
                                                              fast):
    monkeypatch.setattr(cpu_features.platform, "machine", lambda: machine)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: avx512_bf16)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: amx)
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: mkldnn_bf16)
    cpu_features.cpu_has_fast_bfloat16.cache_clear()
    try:
        assert cpu_features.cpu_has_fast_bfloat16() is fast
    finally:
        cpu_features.cpu_has_fast_bfloat16.cache_clear()  # (the real answer again for the other tests)


def test_dtype_follows_use_amp_and_is_not_a_field(tmp_path, bf16_cpu):
    bf16_cpu(True)
    assert RT1Config(device="cpu").dtype == "float32"
    config = RT1Config(device="cpu", use_amp=True)
    assert config.dtype == "bfloat16"  # lerobot-train reads `dtype` to pick Accelerate's mixed precision
    config._save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "config.json").read_text())
    assert "dtype" not in saved and saved["use_amp"] is True and saved["compile_model"] is False


def test_use_amp_trains_and_acts_in_float32_without_native_bf16_and_says_so_once(bf16_cpu, caplog):
    bf16_cpu(False)
    config = tiny_config(image_shape=(3, *HW), use_amp=True)
    with caplog.at_level(logging.WARNING):
        assert [config.dtype, config.dtype] == ["float32", "float32"]  # Accelerate then runs no autocast
    assert sum("no native bfloat16" in r.getMessage() for r in caplog.records) == 1
    # lerobot-eval wraps the rollout in autocast when use_amp is set: the policy acts in float32 anyway
    assert _acting_dtypes(RT1Policy(config).eval(), bf16_cpu) == [torch.float32, torch.float32]


def _acting_dtypes(policy: RT1Policy, bf16_cpu) -> list[torch.dtype]:
    """The token learner's output dtype in one autocast step without, then with native bfloat16."""
    frame = {bench.CAM: torch.rand(1, 3, *HW), OBS_INSTRUCTION: torch.randn(1, 512)}
    dtypes = []
    policy.model.token_learner.register_forward_hook(lambda m, i, out: dtypes.append(out.dtype))
    for fast in (False, True):
        bf16_cpu(fast)
        policy.reset()
        with torch.autocast("cpu", dtype=torch.bfloat16):
            policy.select_action(frame)
    return dtypes


@pytest.mark.parametrize("amp_when_acting, with_native_bf16", [(None, torch.float32), (False, torch.float32),
                                                                (True, torch.bfloat16)])
def test_acting_precision_on_a_cpu_is_float32_unless_asked(bf16_cpu, amp_when_acting, with_native_bf16):
    """Training takes use_amp where the CPU has native bfloat16; acting (batch 1) only with amp_when_acting."""
    config = tiny_config(image_shape=(3, *HW), use_amp=True, amp_when_acting=amp_when_acting)
    bf16_cpu(True)
    assert config.dtype == "bfloat16"
    assert _acting_dtypes(RT1Policy(config).eval(), bf16_cpu) == [torch.float32, with_native_bf16]
    gpu = tiny_config(image_shape=(3, *HW), use_amp=True, amp_when_acting=amp_when_acting)
    gpu.device = "cuda"  # (no GPU needed to read the choice)
    assert gpu.amp_acting is (amp_when_acting is not False)


def test_slow_bf16_depthwise_convs_run_in_float32_under_cpu_autocast():
    encoder = FiLMEfficientNet("efficientnet_b0", image_size=(64, 64)).eval()
    speed_up_encoder(encoder)
    flagged = [m for m in encoder.modules() if isinstance(m, CPUDepthwiseConv2d) and m.float32_under_autocast]
    assert flagged and all(m.groups == m.in_channels > 1 for m in flagged)
    assert all(m.stride == (2, 2) or max(m.kernel_size) > 3 for m in flagged)
    depthwise = [m for m in encoder.modules() if isinstance(m, torch.nn.Conv2d) and m.groups > 1]
    kept = [m for m in depthwise if not getattr(m, "float32_under_autocast", False)]
    assert kept and all(max(m.kernel_size) == 3 and m.stride == (1, 1) for m in kept)
    conv = flagged[0]
    x = torch.randn(2, conv.in_channels, 9, 9)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = conv(x.bfloat16())
    assert out.dtype == torch.bfloat16  # the next layer gets what autocast would give it
    torch.testing.assert_close(out.float(), conv(x.bfloat16().float()), atol=0.02, rtol=0.02)


def _compile_counters() -> tuple[int, int]:
    from torch._dynamo.utils import counters

    return sum(counters["stats"].values()), sum(counters["graph_break"].values())


def test_compiled_policy_trains_and_acts_without_recompiling():
    torch._dynamo.reset()
    config = tiny_config(image_shape=(3, *HW), compile_model=True, compile_backend="aot_eager")  # traces only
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
