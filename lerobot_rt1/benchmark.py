"""Speed and memory of RT-1, measured in one process: ``python -m lerobot_rt1.benchmark``.

Prints one JSON object (and writes it with ``--output``). Full RT-1 size by default: one camera
at 300x300, 6-frame history, EfficientNet-B3, 8 layers, 11 action dims, batch 1. Every latency is a
median (and p90) over repeats after warm-up; every ratio compares figures from this same run.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import statistics
import time
from collections.abc import Callable

import torch
import torchvision
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_rt1.configuration_rt1 import RT1Config
from lerobot_rt1.modeling_rt1 import OBS_INSTRUCTION, RT1Policy

CAM = "observation.images.cam"
CPU_SIZED = dict(vision_backbone="efficientnet_b0", image_size=(64, 64), num_image_tokens=4, dim_model=128,
                 num_layers=2, num_heads=4, head_dim=32)


def _config(device: str, action_dim: int, image_hw: tuple[int, int], **overrides) -> RT1Config:
    config = RT1Config(pretrained_backbone_weights=None, device=device, **overrides)
    config.input_features = {CAM: PolicyFeature(FeatureType.VISUAL, (3, *image_hw))}
    config.output_features = {"action": PolicyFeature(FeatureType.ACTION, (action_dim,))}
    return config


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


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


def _train_step(config: RT1Config, batch_size: int, repeats: int, device: str, hw) -> dict[str, float]:
    policy = RT1Policy(config).to(device).train()
    optimizer = config.get_optimizer_preset().build(policy.parameters())
    t, a = config.n_obs_steps, config.action_dim
    batch = {
        CAM: torch.rand(batch_size, t, 3, *hw, device=device),
        OBS_INSTRUCTION: torch.randn(batch_size, 512, device=device),
        "action.tokens": torch.randint(0, config.num_bins, (batch_size, t, a), device=device),
        "action_is_pad": torch.zeros(batch_size, t, dtype=torch.bool, device=device),
    }
    amp = device.startswith("cuda") and config.use_amp

    def step():
        with torch.autocast(device_type="cuda", dtype=torch.bfloat16, enabled=amp):
            loss, _ = policy.forward(batch)
        loss.backward()
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)

    times = _times_ms(step, repeats, warmup=2, device=device)
    median = statistics.median(times)
    return {"step_ms": round(median, 1), "samples_per_s": round(batch_size / median * 1e3, 2), "batch_size": batch_size}


def run(device: str, repeats: int, steps: int, train_repeats: int, train_batch: int) -> dict:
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
            "torch": torch.__version__,
        },
        "config": {"camera": "1 x 300x300", "history": config.n_obs_steps, "backbone": config.vision_backbone,
                   "layers": config.num_layers, "action_dim": 11, "batch": 1},
        "params": {
            "vision_film_efficientnet": _params(model.vision),
            "token_learner": _params(model.token_learner),
            "transformer": _params(model.transformer),
            "total": _params(policy),
        },
    }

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

    full_train = _config(device, 11, hw, use_amp=device.startswith("cuda"))
    result["train_full_size"] = _train_step(full_train, train_batch, train_repeats, device, hw)
    small = _config(device, 2, (96, 96), **CPU_SIZED)
    result["train_cpu_sized"] = _train_step(small, 8, train_repeats * 2, device, (96, 96))

    result["peak_memory"] = {"rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)}
    if device.startswith("cuda"):
        result["peak_memory"]["cuda_max_allocated_mb"] = round(torch.cuda.max_memory_allocated() / 2**20, 1)
    return result


def _cuda_memory(peak: dict) -> str:
    return f", CUDA {peak['cuda_max_allocated_mb']} MB" if "cuda_max_allocated_mb" in peak else ""


def markdown_table(result: dict) -> str:
    """The README's performance table, from one benchmark result."""
    r, m = result["ratios"], result["machine"]
    rows = [
        ("`select_action` p50 / p90 (closed loop, batch 1)",
         f"{result['select_action']['p50_ms']} / {result['select_action']['p90_ms']} ms ({r['closed_loop_hz']} Hz)"),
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
        (f"training step, full size, batch {result['train_full_size']['batch_size']}",
         f"{result['train_full_size']['step_ms']} ms ({result['train_full_size']['samples_per_s']} samples/s)"),
        (f"training step, CPU-sized, batch {result['train_cpu_sized']['batch_size']}",
         f"{result['train_cpu_sized']['step_ms']} ms ({result['train_cpu_sized']['samples_per_s']} samples/s)"),
        ("peak memory (RSS)", f"{result['peak_memory']['rss_mb']} MB" + _cuda_memory(result["peak_memory"])),
    ]
    head = (f"Full-size RT-1 ({result['params']['total'] / 1e6:.1f} M parameters) on {m['device']} "
            f"({m['name']}, {m['torch_threads']} threads, torch {m['torch']}):\n\n")
    return head + "| measure | value |\n|---|---|\n" + "\n".join(f"| {a} | {b} |" for a, b in rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    parser.add_argument("--repeats", type=int, default=15, help="timed repeats per micro-benchmark")
    parser.add_argument("--steps", type=int, default=20, help="timed select_action steps per episode")
    parser.add_argument("--train-repeats", type=int, default=3)
    parser.add_argument("--train-batch", type=int, default=2, help="batch of the full-size training step")
    parser.add_argument("--output", help="also write the JSON here")
    parser.add_argument("--markdown", action="store_true", help="also print the README's Markdown table")
    args = parser.parse_args()
    result = run(args.device, args.repeats, args.steps, args.train_repeats, args.train_batch)
    text = json.dumps(result, indent=2)
    print(text)
    if args.output:
        with open(args.output, "w") as f:
            f.write(text + "\n")
    if args.markdown:
        print(markdown_table(result))


if __name__ == "__main__":
    main()
