"""Speed and memory of RT-1, measured in one process: ``python benchmarks/benchmark.py``.

Prints one JSON object (and writes it with ``--output``). Full RT-1 size by default: one camera
at 300x300, 6-frame history, EfficientNet-B3, 8 layers, 11 action dims, batch 1. Every latency is a
median (and p90) over repeats after warm-up; every ratio compares figures from this same run.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import torch
import torchvision
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_rt1 import cpu_features
from lerobot_rt1.configuration_rt1 import RT1Config
from lerobot_rt1.cpu_features import cpu_has_fast_bfloat16
from lerobot_rt1.modeling_rt1 import OBS_INSTRUCTION, RT1Policy

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))  # the scripts' launcher settings
from scheduling import CPU_TRAINING_ENV  # noqa: E402

HERE = Path(__file__).resolve().parent

CAM = "observation.images.cam"
# configs/metaworld_cpu.json: RT-1 sized for a CPU, trained at batch 16 on 96x96 frames, 4-d actions.
METAWORLD_CPU = dict(vision_backbone="efficientnet_b0", image_size=(96, 96), n_obs_steps=3, num_image_tokens=8,
                     dim_model=128, num_layers=4, num_heads=4, head_dim=32, dropout=0.1, optimizer_lr=3e-4)
MW_HW = (96, 96)
# configs/quickstart.json: B0 at 64x64 (a 2x2 grid), 2 frames.
QUICKSTART = dict(vision_backbone="efficientnet_b0", image_size=(64, 64), n_obs_steps=2, num_image_tokens=8,
                  dim_model=128, num_layers=4, num_heads=4, head_dim=32, dropout=0.1, optimizer_lr=3e-4,
                  backbone_padding="symmetric", random_shift=(0.0, 0.0))
# The model sizes the shipped configs use: name -> (fields, frame size, action size).
MODEL_SIZES = {"full_size": ({}, (300, 300), 11), "metaworld_cpu": (METAWORLD_CPU, MW_HW, 4),
               "quickstart": (QUICKSTART, (64, 64), 4)}
SECTIONS = ("inference", "deploy", "train_full_size", "train_metaworld_cpu", "precision")
# A robot as `lerobot-rollout` drives one: an SO-100's 6 joints and `front` / `wrist` 640x480 cameras at 30 fps.
ROBOT_JOINTS = ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper"]
ROBOT_CAMERAS = ("front", "wrist")


def _config(device: str, action_dim: int, image_hw: tuple[int, int], **overrides) -> RT1Config:
    config = RT1Config(pretrained_backbone_weights=None, device=device, **overrides)
    config.input_features = {CAM: PolicyFeature(FeatureType.VISUAL, (3, *image_hw))}
    config.output_features = {"action": PolicyFeature(FeatureType.ACTION, (action_dim,))}
    return config


def _cpu_name() -> str:
    return cpu_features.cpuinfo("model name") or platform.processor() or platform.machine()


# what decides CPU kernels: the CPU's vector units, and the variables that cap the ISA torch, oneDNN and MKL use
CPU_FLAGS = ("avx2", "avx512f", "avx512_bf16", "amx_tile", "amx_bf16")
ISA_CAPS = ("ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "MKL_ENABLE_INSTRUCTIONS")


def _cpu_flags() -> list[str]:
    flags = (cpu_features.cpuinfo("flags") or "").split()
    return [flag for flag in CPU_FLAGS if flag in flags]


def _twin(policy: RT1Policy, **options) -> RT1Policy:
    """A copy of ``policy`` (same weights, device and mode) built with other config ``options`` (the CPU
    speed-ups are chosen when a policy is built), to time both in one run."""
    twin = RT1Policy(dataclasses.replace(policy.config, **options), backbone_weights=False)
    twin.load_state_dict(policy.state_dict())
    return twin.to(policy.valid_tokens.device).train(policy.training)


def _linear_twins(policy: RT1Policy) -> dict[str, RT1Policy]:
    """The transformer's linear layers on oneDNN's inner product and on ``nn.Linear``, whatever this CPU
    would choose."""
    return {"onednn": _twin(policy, cpu_onednn_linear=True), "nn_linear": _twin(policy, cpu_onednn_linear=False)}


def _linear_compare(policy: RT1Policy, floor: Callable, steps: int, warmup: int, hw) -> dict:
    """Closed-loop ``select_action`` with the transformer on oneDNN's inner product and on ``nn.Linear``
    (two copies of the policy, same frames), and the bare-B3 floor, interleaved step by step."""
    policy, twin = _linear_twins(policy).values()
    frames = torch.rand(steps + warmup, 1, 3, *hw)
    instruction = torch.randn(1, 512)
    times: dict[str, list[float]] = {"onednn": [], "nn_linear": [], "floor": []}
    same = 0
    policy.reset()
    twin.reset()
    with torch.inference_mode():
        for i in range(steps + warmup):
            obs = {CAM: frames[i], OBS_INSTRUCTION: instruction}
            step: dict[str, object] = {}
            for name, run_step in (("onednn", lambda o=obs: policy.select_action(o)),
                                   ("nn_linear", lambda o=obs: twin.select_action(o)), ("floor", floor)):
                start = time.perf_counter()
                step[name] = run_step()
                times[name].append((time.perf_counter() - start) * 1e3)
            same += int(torch.equal(step["onednn"], step["nn_linear"]))
    rows = {name: _summary(t[warmup:]) for name, t in times.items()}
    return {**rows, "actions_equal": f"{same}/{steps + warmup}",
            "onednn_over_floor": round(rows["onednn"]["p50_ms"] / rows["floor"]["p50_ms"], 3),
            "nn_linear_over_floor": round(rows["nn_linear"]["p50_ms"] / rows["floor"]["p50_ms"], 3),
            "speedup": round(rows["nn_linear"]["p50_ms"] / rows["onednn"]["p50_ms"], 3)}


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def _times_ms(fn: Callable[[], object], repeats: int, warmup: int, device: str) -> list[float]:
    for _ in range(warmup):
        fn()
    _sync(device)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        _sync(device)
        times.append((time.perf_counter() - start) * 1e3)
    return times


def _summary(times: list[float]) -> dict[str, float]:
    ordered = sorted(times)
    return {
        "p50_ms": round(statistics.median(ordered), 2),
        "p90_ms": round(ordered[min(len(ordered) - 1, int(0.9 * len(ordered)))], 2),
        "n": len(ordered),
    }


def _params(module: torch.nn.Module | None) -> int:
    return 0 if module is None else sum(p.numel() for p in module.parameters())


def _episode_latency(
    policy: RT1Policy, batch_size: int, steps: int, warmup: int, device: str, hw, floor: Callable | None = None
) -> tuple[list[float], list[float]]:
    """select_action over a simulated episode (a new frame each step, as lerobot-eval calls it).

    With ``floor``, the floor is timed right after each step too, so both see the same machine load.
    """
    frames = torch.rand(steps + warmup, batch_size, 3, *hw, device=device)
    instruction = torch.randn(batch_size, 512, device=device)
    policy.reset()
    times, floor_times = [], []
    with torch.inference_mode():
        for i in range(steps + warmup):
            obs = {CAM: frames[i], OBS_INSTRUCTION: instruction}
            _sync(device)
            start = time.perf_counter()
            policy.select_action(obs)
            _sync(device)
            elapsed = (time.perf_counter() - start) * 1e3
            if floor is not None:
                start = time.perf_counter()
                floor()
                _sync(device)
                floor_elapsed = (time.perf_counter() - start) * 1e3
            if i >= warmup:
                times.append(elapsed)
                if floor is not None:
                    floor_times.append(floor_elapsed)
    return times, floor_times


def _robot_policy(device: str, **overrides) -> tuple[RT1Policy, Callable, Callable]:
    """Full-size RT-1 for the robot above (30 fps data, history_stride=10) with its processors."""
    from lerobot.policies.factory import make_pre_post_processors

    config = RT1Config(pretrained_backbone_weights=None, device=device, history_stride=10, dataset_fps=30.0,
                       dataset_tasks=["pick up the cube"], **overrides)
    config.input_features = {f"observation.images.{c}": PolicyFeature(FeatureType.VISUAL, (3, 480, 640))
                             for c in ROBOT_CAMERAS}
    config.input_features["observation.state"] = PolicyFeature(FeatureType.STATE, (len(ROBOT_JOINTS),))
    config.output_features = {"action": PolicyFeature(FeatureType.ACTION, (len(ROBOT_JOINTS),))}
    n = len(ROBOT_JOINTS)
    stats = {key: {"min": torch.full((n,), -100.0), "max": torch.full((n,), 100.0)}
             for key in ("observation.state", "action")}
    policy = RT1Policy(config).to(device).eval()
    pre, post = make_pre_post_processors(config, dataset_stats=stats)
    return policy, pre, post


def _deploy_latency(device: str, ticks: int, warmup: int, compare_linear: bool = False, **overrides) -> dict:
    """One control tick as `lerobot-rollout`'s sync inference runs it: the robot's raw observation (uint8
    640x480 frames, joint floats) -> LeRobot's `prepare_observation_for_inference` -> preprocessor ->
    `select_action` -> postprocessor; per-tick p50 / p99 against a 30 fps and a 3 Hz budget. With
    ``compare_linear``, {"onednn": row, "nn_linear": row}: two copies of the policy, the transformer on
    oneDNN's inner product and on ``nn.Linear``, tick by tick on the same observations."""
    import numpy as np
    from lerobot.policies.utils import prepare_observation_for_inference

    policy, pre, post = _robot_policy(device, **overrides)
    variants = _linear_twins(policy) if compare_linear else {"default": policy}
    rng = np.random.default_rng(0)
    times: dict[str, list[float]] = {name: [] for name in variants}
    for each in variants.values():
        each.reset()
    with torch.inference_mode():
        for i in range(ticks + warmup):
            raw = {f"observation.images.{c}": rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
                   for c in ROBOT_CAMERAS}
            raw["observation.state"] = rng.uniform(-100, 100, len(ROBOT_JOINTS)).astype(np.float32)
            for name, each in variants.items():
                _sync(device)
                start = time.perf_counter()
                observation = prepare_observation_for_inference(dict(raw), torch.device(device), "pick up the cube",
                                                                "so100")
                post(each.select_action(pre(observation))).cpu()
                _sync(device)
                if i >= warmup:
                    times[name].append((time.perf_counter() - start) * 1e3)
    rows = {name: _tick_row(t) for name, t in times.items()}
    return rows if compare_linear else rows["default"]


def _tick_row(times: list[float]) -> dict:
    ordered = sorted(times)
    p99 = ordered[min(len(ordered) - 1, math.ceil(0.99 * len(ordered)) - 1)]
    row = {"p50_ms": round(statistics.median(ordered), 2), "p99_ms": round(p99, 2),
           "mean_ms": round(statistics.fmean(ordered), 2), "n": len(ordered)}
    row["holds_30fps"] = row["p99_ms"] <= 1e3 / 30
    row["holds_3hz"] = row["p99_ms"] <= 1e3 / 3
    return row


def _train_setup(config: RT1Config, batch_size: int, device: str, hw,
                 settings: dict | None = None) -> tuple[Callable[[], float], torch.nn.Module]:
    """One LeRobot-like training step (bfloat16 autocast with ``use_amp``, even where the policy would fall
    back to float32, so that it can be timed; float32 loss, grad clipping, Adam) on a fixed random batch;
    returns it and the policy. ``settings``: ``fused`` (Adam's, default automatic) and ``tap_grad`` (False
    leaves the overhanging depthwise weight gradients to oneDNN)."""
    settings = settings or {}
    torch.manual_seed(0)
    if not settings.get("tap_grad", True):
        config = dataclasses.replace(config, cpu_depthwise_tap_grad=False)
    policy = RT1Policy(config).to(device).train()
    preset = config.get_optimizer_preset()
    preset.fused = settings.get("fused", preset.fused)
    optimizer = preset.build(policy.parameters())
    t, a = config.n_obs_steps, config.action_dim
    batch = {
        CAM: torch.rand(batch_size, t, 3, *hw, device=device),
        OBS_INSTRUCTION: torch.randn(batch_size, 512, device=device),
        "action.tokens": torch.randint(0, config.num_bins, (batch_size, t, a), device=device),
        "action_is_pad": torch.zeros(batch_size, t, dtype=torch.bool, device=device),
    }
    amp_dtype = (torch.float16 if config.dtype == "float16" else torch.bfloat16) if config.use_amp else None
    device_type = torch.device(device).type

    def step() -> float:
        with torch.autocast(device_type=device_type, dtype=amp_dtype or torch.float32, enabled=amp_dtype is not None):
            loss, _ = policy.forward(batch)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), config.optimizer_grad_clip_norm)
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        return loss.item()

    return step, policy


def _train_compare(variants: dict[str, RT1Config | tuple[RT1Config, dict]], batch_size: int, repeats: int,
                   device: str, hw) -> dict:
    """Step time of each variant (a config, or a config and ``_train_setup`` settings), their steps
    interleaved (A, B, A, B, ...) so that all see the same machine load; the first step of each
    (compilation, allocator warm-up) is reported on its own."""
    steps, first, times = {}, {}, {name: [] for name in variants}
    for name, variant in variants.items():
        config, settings = variant if isinstance(variant, tuple) else (variant, None)
        steps[name], _ = _train_setup(config, batch_size, device, hw, settings)
        start = time.perf_counter()
        steps[name]()
        _sync(device)
        first[name] = round(time.perf_counter() - start, 2)
        steps[name]()
    for _ in range(repeats):
        for name in variants:
            _sync(device)
            start = time.perf_counter()
            steps[name]()
            _sync(device)
            times[name].append((time.perf_counter() - start) * 1e3)
    rows = {}
    for name in variants:
        median = statistics.median(times[name])
        rows[name] = {"step_ms": round(median, 1), "samples_per_s": round(batch_size / median * 1e3, 2),
                      "first_step_s": first[name]}
    base = rows[next(iter(variants))]["step_ms"]
    for name in variants:
        rows[name]["speedup"] = round(base / rows[name]["step_ms"], 2)
    return {"batch_size": batch_size, **rows}


def _loss_curve_match(config: RT1Config, batch_size: int, steps: int, device: str, hw) -> dict:
    """Loss of float32 and bfloat16-autocast training from the same weights and batch, step by step."""
    curves = {}
    for name, amp in (("fp32", False), ("bf16_amp", True)):
        step, _ = _train_setup(_copy(config, use_amp=amp), batch_size, device, hw)
        curves[name] = [round(step(), 4) for _ in range(steps)]
    gap = max(abs(a - b) / a for a, b in zip(curves["fp32"], curves["bf16_amp"], strict=True))
    return {"steps": steps, **curves, "max_relative_gap": round(gap, 4)}


def _copy(config: RT1Config, **changes) -> RT1Config:
    new = copy.deepcopy(config)
    for key, value in changes.items():
        setattr(new, key, value)
    return new


OP_GROUPS = (  # first match wins
    ("depthwise conv", lambda name, shapes: "conv" in name and _depthwise(shapes)),
    ("other conv", lambda name, shapes: "conv" in name),
    ("batch norm", lambda name, shapes: "batch_norm" in name),
    ("SiLU", lambda name, shapes: "silu" in name),
    ("matmul, softmax, layer norm (FiLM, TokenLearner, transformer)",
     lambda name, shapes: any(k in name for k in ("mm", "linear", "attention", "softmax", "layer_norm", "gelu"))),
    ("optimizer and grad clipping",
     lambda name, shapes: any(k in name for k in ("lerp", "addcdiv", "sqrt", "vector_norm", "_foreach", "addcmul_"))),
    ("casts and copies", lambda name, shapes: any(k in name for k in ("copy", "contiguous", "pad"))),
    ("elementwise (FiLM, squeeze-excitation, residuals, stochastic depth)",
     lambda name, shapes: any(k in name for k in ("mul", "add", "div", "sub", "sigmoid", "sum", "mean", "fill",
                                                  "bernoulli", "where", "zero"))),
)


def _depthwise(shapes) -> bool:
    # convolution (input, weight, ...) / convolution_backward (grad, input, weight, ...): weight (C, 1, k, k)
    return any(len(s) == 4 and s[1] == 1 and s[0] > 1 and s[2] > 1 for s in shapes[1:3] if isinstance(s, list))


def _profile_step(config: RT1Config, batch_size: int, device: str, hw) -> dict:
    """Where one training step's time goes, by phase and by kind of operator (torch.profiler)."""
    from torch.profiler import ProfilerActivity, profile

    step, policy = _train_setup(config, batch_size, device, hw)
    for _ in range(2):
        step()
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        step()
    groups: dict[str, float] = {name: 0.0 for name, _ in OP_GROUPS}
    groups["other"] = 0.0
    total = 0.0
    for event in prof.key_averages(group_by_input_shape=True):
        ms = event.self_cpu_time_total / 1e3
        total += ms
        name = event.key.removeprefix("aten::")
        group = next((g for g, match in OP_GROUPS if match(name, event.input_shapes or [])), "other")
        groups[group] += ms
    share = {g: round(ms / total, 3) for g, ms in sorted(groups.items(), key=lambda kv: -kv[1])}
    return {"profiled_self_cpu_ms": round(total, 1), "share_by_operator": share}


def _phases(config: RT1Config, batch_size: int, repeats: int, device: str, hw) -> dict:
    """A LeRobot training step split into its phases: dataset + preprocessor (a small image dataset
    written to a temp dir, as the MetaWorld recorder writes it), forward, backward, optimizer."""
    import tempfile

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_rt1.processor_rt1 import make_rt1_pre_post_processors

    h, w = hw
    with tempfile.TemporaryDirectory() as tmp:
        features = {CAM: {"dtype": "image", "shape": (h, w, 3), "names": ["height", "width", "channels"]},
                    "action": {"dtype": "float32", "shape": (config.action_dim,), "names": None}}
        dataset = LeRobotDataset.create("local/bench", fps=80, features=features, root=f"{tmp}/ds", use_videos=False)
        rng = torch.Generator().manual_seed(0)
        for episode in range(3):
            for _ in range(40):
                dataset.add_frame({CAM: torch.randint(0, 255, (h, w, 3), dtype=torch.uint8, generator=rng).numpy(),
                                   "action": torch.rand(config.action_dim).numpy(), "task": f"task {episode}"})
            dataset.save_episode()
        dataset.finalize()
        window = [i / 80 for i in config.observation_delta_indices]
        dataset = LeRobotDataset("local/bench", root=f"{tmp}/ds", delta_timestamps={CAM: window, "action": window})
        pre, _ = make_rt1_pre_post_processors(config, dataset_stats=dataset.meta.stats)
        loader = iter(torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=True, num_workers=0))
        policy = RT1Policy(config).to(device).train()
        optimizer = config.get_optimizer_preset().build(policy.parameters())
        phases: dict[str, list[float]] = {"data_loading": [], "preprocessor": [], "forward": [], "backward": [],
                                          "optimizer": []}
        for i in range(repeats + 1):
            marks = [time.perf_counter()]
            batch = next(loader)
            marks.append(time.perf_counter())
            batch = pre(batch)
            marks.append(time.perf_counter())
            loss, _ = policy.forward(batch)
            marks.append(time.perf_counter())
            loss.backward()
            marks.append(time.perf_counter())
            torch.nn.utils.clip_grad_norm_(policy.parameters(), config.optimizer_grad_clip_norm)
            optimizer.step()
            optimizer.zero_grad(set_to_none=True)
            marks.append(time.perf_counter())
            if i:  # the first batch warms up the embedder and allocator
                for name, a, b in zip(phases, marks, marks[1:], strict=False):
                    phases[name].append((b - a) * 1e3)
    return {name: round(statistics.median(v), 1) for name, v in phases.items()}


def _agreement(policy: RT1Policy, steps: int, device: str, hw) -> dict:
    """select_action in float32 and under bfloat16 autocast on the same frames: p50 of each and the
    share of action tokens that agree. Frames drift smoothly (a moving square on a noisy background),
    so the token history and the policy's ring of past frames behave as in a rollout."""
    h, w = hw
    background = torch.rand(1, 3, h, w, device=device) * 0.3
    instruction = torch.randn(1, 512, device=device)
    device_type = torch.device(device).type
    results, times = {}, {}
    for name, amp in (("fp32", False), ("bf16", True)):
        policy.reset()
        tokens, elapsed = [], []
        with torch.inference_mode(), torch.autocast(device_type, dtype=torch.bfloat16, enabled=amp):
            for i in range(steps):
                frame = background.clone()
                y, x = int((0.5 + 0.4 * math.sin(i / 20)) * (h - 40)), int((0.5 + 0.4 * math.cos(i / 31)) * (w - 40))
                frame[..., y : y + 40, x : x + 40] = 1.0
                start = time.perf_counter()
                tokens.append(policy.select_action({CAM: frame, OBS_INSTRUCTION: instruction}))
                _sync(device)
                elapsed.append((time.perf_counter() - start) * 1e3)
        results[name], times[name] = torch.cat(tokens), _summary(elapsed[3:])
    agree = (results["fp32"] == results["bf16"]).float().mean().item()
    return {"steps": steps, "fp32": times["fp32"], "bf16": times["bf16"], "token_agreement": round(agree, 4)}


def _act_compare(variants: dict[str, tuple[RT1Policy, bool]], steps: int, warmup: int, device: str, hw) -> dict:
    """Closed-loop ``select_action`` (batch 1) of each variant, a policy and whether it acts under bfloat16
    autocast, on the same frames, interleaved step by step: p50 / p90, the speed-up over the first variant
    and the share of its tokens each variant gives."""
    frames = torch.rand(steps + warmup, 1, 3, *hw, device=device)
    instruction = torch.randn(1, 512, device=device)
    device_type = torch.device(device).type
    times = {name: [] for name in variants}
    tokens = {name: [] for name in variants}
    for policy, _ in variants.values():
        policy.reset()
    with torch.inference_mode():
        for i in range(steps + warmup):
            for name, (policy, amp) in variants.items():
                with torch.autocast(device_type, dtype=torch.bfloat16, enabled=amp):
                    _sync(device)
                    start = time.perf_counter()
                    tokens[name].append(policy.select_action({CAM: frames[i], OBS_INSTRUCTION: instruction}))
                    _sync(device)
                if i >= warmup:
                    times[name].append((time.perf_counter() - start) * 1e3)
    first = next(iter(variants))
    rows = {name: _summary(t) for name, t in times.items()}
    for name in variants:
        rows[name]["speedup"] = round(rows[first]["p50_ms"] / rows[name]["p50_ms"], 3)
        same = torch.cat(tokens[name]) == torch.cat(tokens[first])
        rows[name]["tokens_equal"] = round(same.float().mean().item(), 4)
    return {"steps": steps, **rows}


def _precision_and_speedups(device: str, repeats: int, steps: int) -> dict:
    """For each model size a shipped config uses (``MODEL_SIZES``): its training step in float32 and under
    bfloat16 autocast (timed even where ``use_amp`` would fall back to float32), and its closed-loop acting
    in float32, under bfloat16 autocast, and in float32 without each acting speed-up (``cpu_fold_batchnorm``,
    ``cpu_onednn_linear``)."""
    out = {}
    for name, (fields, hw, action_dim) in MODEL_SIZES.items():
        config = _config(device, action_dim, hw, **fields)
        batch = 2 if name == "full_size" else 16
        train = _train_compare({"fp32": config, "bf16_amp": _copy(config, use_amp=True)}, batch,
                               max(2, repeats // 3) if name == "full_size" else repeats, device, hw)
        policy = RT1Policy(config).to(device).eval()
        variants = {"fp32": (policy, False), "bf16_autocast": (_twin(policy), True)}
        if device == "cpu":
            variants["fp32_no_batchnorm_folding"] = (_twin(policy, cpu_fold_batchnorm=False), False)
            variants["fp32_no_onednn_linear"] = (_twin(policy, cpu_onednn_linear=False), False)
        act = _act_compare(variants, steps, 3, device, hw)
        out[name] = {"image_size": list(hw), "train": train, "act": act}
    return out


def _train_child(settings: dict, steps: int, batch_size: int) -> None:
    """In a fresh process: time ``steps`` CPU-sized fp32 training steps of ``metaworld_cpu.json``'s model
    with ``_train_setup`` ``settings`` and print their times and page faults as JSON (the allocator
    settings are glibc's environment, read at process start, hence a child for each variant)."""
    config = _config("cpu", 4, MW_HW, **METAWORLD_CPU)
    step, _ = _train_setup(config, batch_size, "cpu", MW_HW, settings)
    step()
    step()
    times, faults = [], []
    for _ in range(steps):
        before, start = resource.getrusage(resource.RUSAGE_SELF).ru_minflt, time.perf_counter()
        step()
        times.append((time.perf_counter() - start) * 1e3)
        faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    in_effect = os.environ.get("MALLOC_MMAP_MAX_") == "0"
    print(json.dumps({"step_ms": times, "faults": faults, "in_effect": in_effect, "rss_mb": rss_mb}))


def _child_json(code: str, *args: str, env: dict | None = None) -> dict:
    """Run ``code`` in a fresh Python process; returns the JSON object its last output line holds. A
    failing child raises with the end of its stderr (the traceback), not only its exit status."""
    proc = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark child process exited with status {proc.returncode}:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _child_env(settings: dict) -> dict:
    """The environment of a child with ``settings``: ``allocator`` (default True) is ``CPU_TRAINING_ENV``."""
    env = {k: v for k, v in os.environ.items() if k not in CPU_TRAINING_ENV}
    return {**env, **CPU_TRAINING_ENV} if settings.get("allocator", True) else env


def _children_compare(variants: dict[str, dict], rounds: int, steps: int, batch_size: int = 16) -> dict:
    """The CPU-sized fp32 step of each variant (settings: ``allocator``, ``fused``, ``tap_grad``) in its
    own child process, the variants alternated ``rounds`` times (the same machine load for all); speed-ups
    against the first."""
    runs = {name: [] for name in variants}
    code = (f"import json, sys; sys.path.insert(0, {str(HERE)!r}); from benchmark import _train_child; "
            f"_train_child(json.loads(sys.argv[1]), {steps}, {batch_size})")
    for _ in range(rounds):
        for name, settings in variants.items():
            runs[name].append(_child_json(code, json.dumps(settings), env=_child_env(settings)))
    rows = {}
    for name, results in runs.items():
        times = [t for r in results for t in r["step_ms"]]
        faults = [f for r in results for f in r["faults"]]
        rows[name] = {"step_ms": round(statistics.median(times), 1),
                      "page_faults_per_step": int(statistics.median(faults)), "steps": len(times),
                      "in_effect": all(r["in_effect"] for r in results),
                      "peak_rss_mb": round(max(r["rss_mb"] for r in results), 1)}
    base = rows[next(iter(variants))]["step_ms"]
    for name in variants:
        rows[name]["speedup"] = round(base / rows[name]["step_ms"], 2)
    return {"batch_size": batch_size, "precision": "fp32", **rows}


# The CPU step's speed-ups, all on in the project's training commands: off, they give glibc's malloc
# settings, torch's default Adam and oneDNN's depthwise weight gradients.
SPEEDUPS_OFF = {"allocator": False, "fused": False, "tap_grad": False}


def _compile_child(device: str, overrides: dict, action_dim: int, batch_size: int, steps: int) -> None:
    """In a fresh process: time the first (compiling) step and ``steps`` later ones of a ``torch.compile``d
    training step (``_config`` with ``overrides``), printed as JSON."""
    overrides = {k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()}  # JSON gave lists
    config = _config(device, action_dim, overrides["image_size"], **overrides, compile_model=True)
    step, _ = _train_setup(config, batch_size, device, overrides["image_size"])
    start = time.perf_counter()
    step()
    _sync(device)
    first = time.perf_counter() - start
    times = _times_ms(step, steps, 0, device)
    print(json.dumps({"first_step_s": round(first, 1), "step_ms": round(statistics.median(times), 1)}))


def _compile_cache_compare(device: str, overrides: dict, action_dim: int, batch_size: int = 16,
                           steps: int = 3, backend: str = "inductor") -> dict:
    """What ``torch.compile`` costs a new process: the compiled step in two child processes that share
    a new, empty inductor cache (``TORCHINDUCTOR_CACHE_DIR``). The first compiles from nothing (a first
    run on a machine); the second finds the first's compiled graphs on disk, as a ``--resume`` leg or
    an evaluation on the same machine does (inductor's FX-graph and AOTAutograd caches, on by default)."""
    rows = {}
    with tempfile.TemporaryDirectory(prefix="rt1_inductor_cache_") as cache:
        env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": cache}
        code = (f"import json, sys; sys.path.insert(0, {str(HERE)!r}); from benchmark import _compile_child; "
                f"_compile_child({device!r}, json.loads(sys.argv[1]), {action_dim}, {batch_size}, {steps})")
        for name in ("empty_cache", "warm_cache"):
            rows[name] = _child_json(code, json.dumps({**overrides, "compile_backend": backend}), env=env)
        cache_mb = sum(f.stat().st_size for f in Path(cache).rglob("*") if f.is_file()) / 2**20
    return {"batch_size": batch_size, **rows, "cache_mb": round(cache_mb, 1)}


def run(device: str, repeats: int, steps: int, train_repeats: int, train_batch: int, agreement_steps: int = 0,
        compile_rows: bool = False, sections: tuple[str, ...] = SECTIONS) -> dict:
    torch.manual_seed(0)
    hw = (300, 300)
    config = _config(device, 11, hw)
    policy = RT1Policy(config).to(device).eval()
    model = policy.model
    result: dict = {
        "machine": {
            "device": device,
            "name": torch.cuda.get_device_name() if device.startswith("cuda") else _cpu_name(),
            "torch_threads": torch.get_num_threads(),
            **({"native_bf16": cpu_has_fast_bfloat16(), "cpu_flags": _cpu_flags(),
                "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
                "isa_caps": {k: os.environ[k] for k in ISA_CAPS if k in os.environ},
                "onednn_linear": cpu_features.onednn_linear_pays()} if device == "cpu" else {}),
            "torch": torch.__version__,
        },
        # the select_action sections' model (the deploy section describes its own robot and cameras)
        "config": {"camera": "1 x 300x300" if set(sections) - {"deploy"} else None, "history": config.n_obs_steps,
                   "backbone": config.vision_backbone, "layers": config.num_layers, "action_dim": 11, "batch": 1},
        "params": {
            "vision_film_efficientnet": _params(model.vision),
            "token_learner": _params(model.token_learner),
            "transformer": _params(model.transformer),
            "total": _params(policy),
        },
    }

    if "inference" in sections:
        # The floor: one bare torchvision B3 `features` pass on one frame of the same size, timed
        # alternately with select_action steps.
        bare = torchvision.models.efficientnet_b3().features.to(device).eval()
        frame = torch.rand(1, 3, *hw, device=device)
        with torch.inference_mode():
            times, floor_times = _episode_latency(policy, 1, steps, 3, device, hw, floor=lambda: bare(frame))
        floor, latency = _summary(floor_times), _summary(times)
        result["floor_bare_b3_one_frame"] = floor
        result["select_action"] = latency

        # Where select_action's time goes: encoding the new frame vs. the transformer pass.
        instruction = torch.randn(1, 512, device=device)
        with torch.inference_mode():
            tokens = model.encode_frames([frame[:, None]], instruction).expand(-1, config.n_obs_steps, -1, -1)
            result["breakdown"] = {
                "encode_new_frame": _summary(_times_ms(lambda: model.encode_frames([frame[:, None]], instruction),
                                                       repeats, 3, device)),
                "transformer_pass": _summary(_times_ms(lambda: model.decode(tokens, last_frame_only=True),
                                                       repeats, 3, device)),
            }

        # Naive baselines: re-encode all 6 frames every step, then one transformer pass; and the
        # straightforward RT-1 that also decodes the 11 action tokens one transformer pass at a time.
        window = {CAM: torch.rand(1, config.n_obs_steps, 3, *hw, device=device), OBS_INSTRUCTION: instruction}

        def straightforward():
            frames = model.encode_frames([window[CAM]], instruction)
            for _ in range(config.action_dim):
                model.decode(frames, last_frame_only=True)

        with torch.inference_mode():
            naive = _summary(_times_ms(lambda: policy.predict_action_chunk(window), max(3, repeats // 2), 2, device))
            straight = _summary(_times_ms(straightforward, 3, 1, device))
        result["naive_recompute_6_frames"] = naive
        result["naive_recompute_6_frames_autoregressive_decoding"] = straight

        ar_config = _config(device, 11, hw, autoregressive=True)
        ar_policy = RT1Policy(ar_config).to(device).eval()
        autoregressive = _summary(_episode_latency(ar_policy, 1, max(5, steps // 2), 3, device, hw)[0])
        result["autoregressive_ablation_select_action"] = autoregressive
        del ar_policy

        batched = _summary(_episode_latency(policy, 4, max(5, steps // 2), 2, device, hw)[0])
        result["select_action_batch4"] = {**batched, "per_env_ms": round(batched["p50_ms"] / 4, 2)}

        result["ratios"] = {
            "select_action_over_floor": round(latency["p50_ms"] / floor["p50_ms"], 3),
            "naive_over_select_action": round(naive["p50_ms"] / latency["p50_ms"], 2),
            "naive_autoregressive_over_select_action": round(straight["p50_ms"] / latency["p50_ms"], 2),
            "autoregressive_over_select_action": round(autoregressive["p50_ms"] / latency["p50_ms"], 2),
            "batch4_per_env_over_batch1": round(batched["p50_ms"] / 4 / latency["p50_ms"], 3),
            "closed_loop_hz": round(1e3 / latency["p50_ms"], 2),
        }

        if device == "cpu":
            result["select_action_linear"] = _linear_compare(policy, lambda: bare(frame), steps, 3, hw)

        if agreement_steps:
            result["select_action_bf16"] = _agreement(policy, agreement_steps, device, hw)

    if "deploy" in sections:
        # every_tick: a frame encoded and an action at each 30 fps tick; hold: the model at 3 Hz (every
        # 10th tick), its action repeated in between (p99 is then the acting tick's latency)
        result["deploy"] = {
            "robot": f"{len(ROBOT_CAMERAS)} cameras 640x480 -> 300x300, {len(ROBOT_JOINTS)} joints, 30 fps data, "
                     "history_stride=10",
            "budget_ms": {"30fps": round(1e3 / 30, 2), "3hz": round(1e3 / 3, 2)},
            "every_tick": _deploy_latency(device, max(10, steps), 3),
            # the same tick with the transformer on oneDNN's inner product and on nn.Linear, interleaved
            **({"every_tick_linear": _deploy_latency(device, max(10, steps), 3, compare_linear=True)}
               if device == "cpu" else {}),
            "hold": _deploy_latency(device, max(30, 3 * steps), 3, history_stride_control="hold"),
        }

    full = _config(device, 11, hw)
    if "train_full_size" in sections:
        result["train_full_size"] = _train_compare(
            {"fp32": full, "bf16_amp": _copy(full, use_amp=True)}, train_batch, train_repeats, device, hw)
    if "train_metaworld_cpu" in sections:
        mw = _config(device, 4, MW_HW, **METAWORLD_CPU)
        mw_variants = {"fp32": mw, "bf16_amp": _copy(mw, use_amp=True)}
        if compile_rows:
            mw_variants["fp32_compiled"] = _copy(mw, compile_model=True)
            if device != "cpu" or result["machine"]["native_bf16"]:  # (emulated bf16 is several times slower)
                mw_variants["bf16_amp_compiled"] = _copy(mw, compile_model=True, use_amp=True)
        rows = result["train_metaworld_cpu"] = _train_compare(mw_variants, 16, train_repeats * 3, device, MW_HW)
        if compile_rows:
            rows["compile_cache"] = _compile_cache_compare(device, METAWORLD_CPU, 4)
        if device == "cpu":
            rows["allocator"] = _children_compare(
                {"glibc_default": {"allocator": False}, "keep_freed_memory": {}}, 2, train_repeats * 2)
            rows["depthwise_tap_grad"] = _train_compare(
                {"onednn": (mw, {"tap_grad": False}), "taps": mw}, 16, train_repeats * 3, device, MW_HW)
            rows["all_speedups"] = _children_compare({"none": SPEEDUPS_OFF, "defaults": {}}, 3, train_repeats * 2)
        rows["optimizer"] = _train_compare({"default": (mw, {"fused": False}), "fused": mw}, 16,
                                           train_repeats * 3, device, MW_HW)
        rows["loss_curve"] = _loss_curve_match(mw, 16, 20, device, MW_HW)
        rows["profile_fp32"] = _profile_step(mw, 16, device, MW_HW)
        rows["profile_bf16_amp"] = _profile_step(_copy(mw, use_amp=True), 16, device, MW_HW)
        rows["phases_fp32_ms"] = _phases(mw, 16, train_repeats * 2, device, MW_HW)
    if device.startswith("cuda") and "train_full_size" in sections:
        result["train_full_size_batch32"] = _train_compare(
            {"fp32": full, "bf16_amp": _copy(full, use_amp=True), "bf16_amp_compiled": _copy(full, use_amp=True,
                                                                                          compile_model=True)},
            32, train_repeats * 3, device, hw)

    if "precision" in sections:
        result["precision"] = _precision_and_speedups(device, train_repeats * 3, max(10, steps))

    result["peak_memory"] = {"rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)}
    if device.startswith("cuda"):
        result["peak_memory"]["cuda_max_allocated_mb"] = round(torch.cuda.max_memory_allocated() / 2**20, 1)
    return result


def _cuda_memory(peak: dict) -> str:
    return f", CUDA {peak['cuda_max_allocated_mb']} MB" if "cuda_max_allocated_mb" in peak else ""


def _pair_row(label: str, rows: dict, before: str, after: str) -> tuple[str, str]:
    """A table row comparing two interleaved fp32 variants of the CPU-sized step."""
    return (f"  fp32 step, {label}",
            f"{rows[before]['step_ms']} / {rows[after]['step_ms']} ms ({rows[after]['speedup']}x)")


def _train_rows(label: str, rows: dict) -> list[tuple[str, str]]:
    variants = [k for k, v in rows.items() if isinstance(v, dict) and "step_ms" in v]
    out = []
    for name in variants:
        row = rows[name]
        compiled = f", first step {row['first_step_s']} s" if "compiled" in name else ""
        out.append((f"training step, {label}, batch {rows['batch_size']}, {name}",
                    f"{row['step_ms']} ms ({row['samples_per_s']} samples/s, {row['speedup']}x of fp32{compiled})"))
    return out


def _phase_sums(phases: dict) -> list[float]:
    return [round(phases["data_loading"] + phases["preprocessor"], 1), phases["forward"], phases["backward"],
            phases["optimizer"]]


def _shares(profile: dict) -> str:
    return ", ".join(f"{name} {share:.0%}" for name, share in profile["share_by_operator"].items() if share >= 0.03)


def markdown_table(result: dict) -> str:
    """The README's performance table, from one benchmark result."""
    m, rows = result["machine"], []
    if "select_action" in result:
        r = result["ratios"]
        rows += [
            ("`select_action` p50 / p90 (closed loop, batch 1)",
             f"{result['select_action']['p50_ms']} / {result['select_action']['p90_ms']} ms "
             f"({r['closed_loop_hz']} Hz)"),
            ("floor: bare torchvision B3, one frame (same run)", f"{result['floor_bare_b3_one_frame']['p50_ms']} ms"),
            ("`select_action` / floor", f"{r['select_action_over_floor']}x"),
            ("  of which: encode the new frame / transformer pass",
             f"{result['breakdown']['encode_new_frame']['p50_ms']} / "
             f"{result['breakdown']['transformer_pass']['p50_ms']} ms"),
            ("naive: re-encode 6 frames, one pass", f"{result['naive_recompute_6_frames']['p50_ms']} ms "
             f"({r['naive_over_select_action']}x slower)"),
            ("naive: re-encode 6 frames, 11 autoregressive passes",
             f"{result['naive_recompute_6_frames_autoregressive_decoding']['p50_ms']} ms "
             f"({r['naive_autoregressive_over_select_action']}x slower)"),
            ("autoregressive ablation (token cache, 11 passes)",
             f"{result['autoregressive_ablation_select_action']['p50_ms']} ms "
             f"({r['autoregressive_over_select_action']}x slower)"),
            ("4 envs batched, per env", f"{result['select_action_batch4']['per_env_ms']} ms "
             f"({r['batch4_per_env_over_batch1']}x of batch 1)"),
        ]
    if "select_action_linear" in result:
        lin = result["select_action_linear"]
        rows.append(("`select_action` p50, transformer on oneDNN's inner product / `nn.Linear` (interleaved)",
                     f"{lin['onednn']['p50_ms']} / {lin['nn_linear']['p50_ms']} ms ({lin['onednn_over_floor']}x / "
                     f"{lin['nn_linear_over_floor']}x the floor; actions equal {lin['actions_equal']}; this CPU "
                     f"{'takes' if m.get('onednn_linear') else 'keeps'} "
                     f"{'oneDNN' if m.get('onednn_linear') else '`nn.Linear`'})"))
    if "train_full_size" in result:
        rows += _train_rows("full size", result["train_full_size"])
    if "train_metaworld_cpu" in result:
        mw = result["train_metaworld_cpu"]
        rows += _train_rows("`metaworld_cpu.json`", mw)
        if "allocator" in mw:
            alloc = mw["allocator"]
            speedup = alloc["keep_freed_memory"].get("speedup", alloc.get("speedup"))  # (older results: one level up)
            rows.append(("  fp32 step, glibc's default malloc / `CPU_TRAINING_ENV` (separate processes)",
                         f"{alloc['glibc_default']['step_ms']} / {alloc['keep_freed_memory']['step_ms']} ms "
                         f"({speedup}x); page faults per step "
                         f"{alloc['glibc_default']['page_faults_per_step']:,} / "
                         f"{alloc['keep_freed_memory']['page_faults_per_step']:,}; peak RSS "
                         f"{alloc['glibc_default']['peak_rss_mb']} / {alloc['keep_freed_memory']['peak_rss_mb']} MB"))
        if "depthwise_tap_grad" in mw:
            rows.append(_pair_row("oneDNN's / tap-by-tap depthwise weight gradient", mw["depthwise_tap_grad"],
                                  "onednn", "taps"))
        if "all_speedups" in mw:
            both = mw["all_speedups"]
            rows.append(("  fp32 step, the speed-ups off / on (allocator, fused Adam, tap grad; separate processes)",
                         f"{both['none']['step_ms']} / {both['defaults']['step_ms']} ms "
                         f"(**{both['defaults']['speedup']}x**)"))
        if "compile_cache" in mw:
            cc = mw["compile_cache"]
            rows.append(("  compiled fp32 step in a new process: first step, empty / warm inductor cache",
                         f"{cc['empty_cache']['first_step_s']} / {cc['warm_cache']['first_step_s']} s "
                         f"(then {cc['empty_cache']['step_ms']} / {cc['warm_cache']['step_ms']} ms a step; "
                         f"cache {cc['cache_mb']} MB)"))
        if "optimizer" in mw:
            rows.append(_pair_row("torch's default Adam / fused Adam", mw["optimizer"], "default", "fused"))
        rows += [
            ("  bf16 vs fp32 loss, 20 steps from the same weights: max relative gap",
             f"{mw['loss_curve']['max_relative_gap']:.2%}"),
            ("  fp32 step by phase: data + preprocessor / forward / backward / optimizer",
             " / ".join(f"{v} ms" for v in _phase_sums(mw["phases_fp32_ms"]))),
            ("  fp32 step by operator", _shares(mw["profile_fp32"])),
            ("  bf16 step by operator", _shares(mw["profile_bf16_amp"])),
        ]
    if "select_action_bf16" in result:
        bf16 = result["select_action_bf16"]
        rows.append((f"`select_action` fp32 / bf16 autocast p50, {bf16['steps']} steps",
                     f"{bf16['fp32']['p50_ms']} / {bf16['bf16']['p50_ms']} ms, "
                     f"{bf16['token_agreement']:.1%} of tokens equal"))
    for size, both in result.get("precision", {}).items():
        train, act = both["train"], both["act"]
        bf16, px = act["bf16_autocast"], both["image_size"][0]
        rows.append((f"{size} ({px} px): training step fp32 / bf16 autocast, batch {train['batch_size']}",
                     f"{train['fp32']['step_ms']} / {train['bf16_amp']['step_ms']} ms "
                     f"({train['bf16_amp']['speedup']}x)"))
        rows.append((f"{size}: `select_action` fp32 / bf16 autocast p50",
                     f"{act['fp32']['p50_ms']} / {bf16['p50_ms']} ms ({bf16['speedup']}x, "
                     f"{bf16['tokens_equal']:.0%} of tokens equal)"))
        for option in ("batchnorm_folding", "onednn_linear"):
            if f"fp32_no_{option}" in act:
                off = act[f"fp32_no_{option}"]
                rows.append((f"{size}: `select_action` without / with {option.replace('_', ' ')}",
                             f"{off['p50_ms']} / {act['fp32']['p50_ms']} ms ({1 / off['speedup']:.2f}x)"))
    rows.append(("peak memory (RSS)", f"{result['peak_memory']['rss_mb']} MB" + _cuda_memory(result["peak_memory"])))
    model = (f"Full-size RT-1 ({result['params']['total'] / 1e6:.1f} M parameters)" if "select_action" in result
             else "RT-1")
    head = f"{model} on {m['device']} ({m['name']}, {m['torch_threads']} threads, torch {m['torch']}):\n\n"
    return head + "| measure | value |\n|---|---|\n" + "\n".join(f"| {a} | {b} |" for a, b in rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    parser.add_argument("--repeats", type=int, default=15, help="timed repeats per micro-benchmark")
    parser.add_argument("--steps", type=int, default=20, help="timed select_action steps per episode")
    parser.add_argument("--train-repeats", type=int, default=3)
    parser.add_argument("--train-batch", type=int, default=2, help="batch of the full-size training step")
    parser.add_argument("--agreement-steps", type=int, default=1000,
                        help="select_action steps compared between fp32 and bf16 autocast (0 skips)")
    parser.add_argument("--compile", action="store_true",
                        help="also time torch.compile'd training (compiles for minutes on a CPU)")
    parser.add_argument("--sections", nargs="+", choices=SECTIONS, default=list(SECTIONS),
                        help="what to measure (default: all): select_action, the full-size or the CPU-sized "
                             "training step")
    parser.add_argument("--output", help="also write the JSON here")
    parser.add_argument("--markdown", action="store_true", help="also print the README's Markdown table")
    args = parser.parse_args()

    def fail(message: str) -> None:  # one `error:` line (argparse's own error prints its usage first)
        parser.exit(2, f"{parser.prog}: error: {message}\n")

    if args.device.startswith("cuda") and not torch.cuda.is_available():
        fail(f"--device {args.device}: CUDA is not available here")
    if args.output and not Path(args.output).resolve().parent.is_dir():
        fail(f"--output {args.output}: its folder does not exist")
    for name in ("repeats", "steps", "train_repeats", "train_batch"):
        if getattr(args, name) < 1:
            fail(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    result = run(args.device, args.repeats, args.steps, args.train_repeats, args.train_batch, args.agreement_steps,
                 args.compile, tuple(args.sections))
    text = json.dumps(result, indent=2)
    print(text)
    if args.output:
        with open(args.output, "w") as f:
            f.write(text + "\n")
    if args.markdown:
        print(markdown_table(result))


if __name__ == "__main__":
    main()
