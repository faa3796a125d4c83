"""RT-1's history spaced over a recording of any fps (``history_stride``), in training and closed loop."""

import pytest
import torch
from helpers import assert_same_tokens, tiny_config, window_logits
from torch import nn

from lerobot_rt1 import RT1Config, RT1Policy
from lerobot_rt1.modeling_rt1 import OBS_INSTRUCTION

CAM = "observation.images.cam"


def responsive(policy: RT1Policy) -> RT1Policy:
    """In eval mode, with BatchNorm statistics of real frames (a new EfficientNet's defaults make its
    eval-mode output almost constant) and FiLM active, so that other frames give clearly other tokens."""
    with torch.no_grad():
        for film in [*policy.model.vision.films, policy.model.vision.proj_film]:
            film.mult.weight.normal_(std=0.02)
            film.add.weight.normal_(std=0.02)
        norms = [m for m in policy.model.modules() if isinstance(m, nn.BatchNorm2d)]
        for norm in norms:
            norm.reset_running_stats()
            norm.momentum = None  # a plain average over the batches below
        policy.train()
        g = torch.Generator().manual_seed(5)
        for _ in range(4):
            policy.model.vision(torch.rand(8, 3, 48, 64, generator=g), torch.randn(8, 512, generator=g))
    return policy.eval()


def test_delta_indices_space_the_window():
    config = RT1Config(history_stride=10, device="cpu")
    assert config.observation_delta_indices == [-50, -40, -30, -20, -10, 0]
    assert config.action_delta_indices == config.observation_delta_indices
    assert RT1Config(device="cpu").observation_delta_indices == [-5, -4, -3, -2, -1, 0]  # default unchanged
    with pytest.raises(ValueError, match="history_stride must be >= 1"):
        RT1Config(history_stride=0, device="cpu")
    with pytest.raises(ValueError, match="history_stride_control"):
        RT1Config(history_stride=3, history_stride_control="skip", device="cpu")
    with pytest.raises(ValueError, match="autoregressive"):
        RT1Config(history_stride=3, autoregressive=True, device="cpu")


def spaced_window(frames: torch.Tensor, tick: int, stride: int, length: int) -> torch.Tensor:
    """Frames (ticks, B, 3, H, W) -> the window ending at ``tick`` (B, T, 3, H, W), clamped at the first."""
    index = [max(0, tick - k * stride) for k in range(length - 1, -1, -1)]
    return frames[index].transpose(0, 1)


def count_encodings(policy: RT1Policy) -> list[int]:
    calls = [0]
    policy.model.vision.register_forward_hook(lambda *_: calls.__setitem__(0, calls[0] + 1))
    return calls


def test_every_tick_acts_from_the_spaced_window_encoding_each_frame_once():
    stride, length, ticks = 3, 4, 14
    policy = responsive(RT1Policy(tiny_config(n_obs_steps=length, history_stride=stride)))
    g = torch.Generator().manual_seed(1)
    frames = torch.rand(ticks, 2, 3, 48, 64, generator=g)
    instruction = torch.randn(2, 512, generator=g)
    with torch.no_grad():  # the test means something: other frames, clearly other tokens
        a, b = (policy.model.encode_frames([frames[i : i + 1].transpose(0, 1)], instruction) for i in (0, 1))
    assert (a - b).abs().max() > 1e-2
    calls = count_encodings(policy)
    policy.reset()
    for tick in range(ticks):
        tokens = policy.select_action({CAM: frames[tick], OBS_INSTRUCTION: instruction})
        window = spaced_window(frames, tick, stride, length)
        with torch.no_grad():
            reference = policy.model.encode_frames([window], instruction)
        # (one frame at a time against a window in one batch: the kernels round differently, by up to
        # ~2e-4 on an AVX-512 host; a wrong frame in the history is off by more than 1e-2, checked above)
        torch.testing.assert_close(policy.history.tokens, reference, rtol=1e-3, atol=1e-3)
        assert_same_tokens(tokens, window_logits(policy, {CAM: window, OBS_INSTRUCTION: instruction}))
    # one encoder pass per tick for the streamed frame (never a frame twice), plus the two references' passes
    assert calls[0] == ticks + 2 * ticks


def test_hold_runs_the_model_every_stride_ticks_and_repeats_its_action():
    stride, length, ticks = 4, 3, 13
    policy = responsive(RT1Policy(tiny_config(n_obs_steps=length, history_stride=stride,
                                              history_stride_control="hold")))
    g = torch.Generator().manual_seed(2)
    frames = torch.rand(ticks, 2, 3, 48, 64, generator=g)
    instruction = torch.randn(2, 512, generator=g)
    calls = count_encodings(policy)
    policy.reset()
    actions = [policy.select_action({CAM: frames[t], OBS_INSTRUCTION: instruction}) for t in range(ticks)]
    assert calls[0] == len(range(0, ticks, stride))  # ticks 0, 4, 8, 12
    for tick in range(ticks):
        acted = tick - tick % stride
        assert torch.equal(actions[tick], actions[acted])
        if tick == acted:  # the history holds the frames acted on: spaced by the stride
            window = {CAM: spaced_window(frames, acted, stride, length), OBS_INSTRUCTION: instruction}
            assert_same_tokens(actions[tick], window_logits(policy, window))
    with torch.no_grad():
        reference = policy.model.encode_frames([spaced_window(frames, 12, stride, length)], instruction)
    # (one frame at a time against a window in one batch: the kernels round differently, see above)
    torch.testing.assert_close(policy.history.tokens, reference, rtol=1e-3, atol=1e-3)
    policy.reset()  # a new episode acts at its first tick
    policy.select_action({CAM: frames[1], OBS_INSTRUCTION: instruction})
    acting = len(range(0, ticks, stride))
    assert calls[0] == acting + acting + 1 + 1  # streamed, reference windows, the last reference, the new episode


def test_set_control_rate_keeps_the_trained_spacing_in_seconds(caplog):
    policy = RT1Policy(tiny_config(history_stride=10, dataset_fps=30.0))
    assert policy.set_control_rate(3) == 1 and policy.history.stride == 1  # RT-1's 3 Hz: each tick a frame
    assert policy.set_control_rate(30) == 10 and policy.history.stride == 10
    assert policy.set_control_rate(6) == 2
    with pytest.raises(ValueError, match=r"history frames 0.333 s apart \(30 fps data, history_stride=10\); at 4 Hz"):
        policy.set_control_rate(4)
    fractal = RT1Policy(tiny_config(dataset_fps=3.0))  # consecutive frames of 3 fps data, on a 30 Hz loop
    assert fractal.set_control_rate(30) == 10
    with pytest.raises(ValueError, match="at 1 Hz that is 0.333 ticks"):
        fractal.set_control_rate(1)
    unknown = RT1Policy(tiny_config(history_stride=2))
    assert unknown.set_control_rate(30) == 2 and "does not say its training fps" in caplog.text
