"""The benchmark (``benchmarks/benchmark.py``): its rows run, its comparisons measure what they say."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch
from helpers import TINY, tiny_config

from lerobot_rt1 import RT1Policy

BENCHMARKS = Path(__file__).parents[2] / "benchmarks"
sys.path.insert(0, str(BENCHMARKS))
import benchmark as bench  # noqa: E402

HW = (48, 64)


def test_allocator_settings_remove_the_page_faults_of_each_training_step():
    # each variant in its own process (glibc reads the settings at start), CPU-sized RT-1 at the
    # benchmark's batch 16 (at batch 4 glibc's own threshold sometimes settles and the faults vanish)
    rows = bench._children_compare({"glibc_default": {"allocator": False}, "keep_freed_memory": {}},
                                   rounds=1, steps=2, batch_size=16)
    default, keep = rows["glibc_default"], rows["keep_freed_memory"]
    assert not default["in_effect"] and keep["in_effect"]
    assert default["page_faults_per_step"] > 5_000, default  # glibc hands the step's memory back each time
    assert keep["page_faults_per_step"] < default["page_faults_per_step"] / 10, rows


def test_settings_reach_the_step():
    config = tiny_config(image_shape=(3, *HW))
    _, policy = bench._train_setup(config, 2, "cpu", HW, {"tap_grad": False})
    from lerobot_rt1.cpu_speed import CPUDepthwiseConv2d

    assert not any(m.tap_grad for m in policy.modules() if isinstance(m, CPUDepthwiseConv2d))


def test_markdown_table_of_one_section():
    # the committed CPU-sized-training-only result (`--sections train_metaworld_cpu`) and the full one
    results = BENCHMARKS / "results"
    part = bench.markdown_table(json.loads((results / "benchmark_cpu_train.json").read_text()))
    assert part.startswith("RT-1 on cpu") and "glibc's default malloc" in part and "select_action" not in part
    assert "torch's default Adam / fused Adam" in part
    amd = bench.markdown_table(json.loads((results / "benchmark_cpu_train_amd.json").read_text()))
    assert "tap-by-tap depthwise weight gradient" in amd and "the speed-ups off / on" in amd
    assert "(1.22x); page faults" in amd  # the allocator row of the newer layout (speed-up per variant)
    full = bench.markdown_table(json.loads((results / "benchmark_cpu.json").read_text()))
    assert full.startswith("Full-size RT-1") and "`select_action` p50" in full and "full size, batch 2" in full


def test_command_line_errors_are_one_line(tmp_path, monkeypatch, capsys):
    for args, message in ((["--device", "cuda:7"], "CUDA is not available"),
                          (["--output", str(tmp_path / "no/such/dir/x.json")], "its folder does not exist"),
                          (["--repeats", "0"], "--repeats must be >= 1")):
        if args[0] == "--device" and torch.cuda.is_available():
            continue
        monkeypatch.setattr(sys, "argv", ["benchmark.py", *args])
        with pytest.raises(SystemExit) as exit_:
            bench.main()
        err = capsys.readouterr().err
        assert exit_.value.code == 2 and err.count("\n") == 1 and err.startswith("benchmark.py: error: "), err
        assert message in err


def test_bf16_loss_curve_tracks_fp32():
    config = tiny_config(image_shape=(3, *HW), optimizer_lr=1e-3)
    curves = bench._loss_curve_match(config, batch_size=4, steps=12, device="cpu", hw=HW)
    for name in ("fp32", "bf16_amp"):
        assert curves[name][-1] < curves[name][0] - 0.5, curves  # both learn the fixed batch
    assert curves["max_relative_gap"] < 0.02, curves


def test_benchmark_times_compilation_in_new_processes_sharing_one_cache():
    tiny = {k: v for k, v in TINY.items() if k not in ("device", "pretrained_backbone_weights")}
    overrides = {**tiny, "image_size": HW}
    rows = bench._compile_cache_compare("cpu", overrides, 3, batch_size=2, steps=1, backend="eager")
    assert set(rows) == {"batch_size", "empty_cache", "warm_cache", "cache_mb"} and rows["batch_size"] == 2
    assert set(rows["empty_cache"]) == set(rows["warm_cache"]) == {"first_step_s", "step_ms"}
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
    rows = bench._train_compare({"a": config, "b": (bench._copy(config, dropout=0.0), {"fused": False})}, 2, 2,
                                "cpu", HW)
    assert rows["b"]["speedup"] == round(rows["a"]["step_ms"] / rows["b"]["step_ms"], 2)  # a ratio of this run
    profile = bench._profile_step(config, 2, "cpu", HW)
    assert abs(sum(profile["share_by_operator"].values()) - 1) < 0.01
    assert profile["share_by_operator"]["depthwise conv"] > 0


def test_benchmark_phases_and_agreement_run():
    config = tiny_config(image_shape=(3, *HW))
    phases = bench._phases(config, 2, 2, "cpu", HW)
    assert set(phases) == {"data_loading", "preprocessor", "forward", "backward", "optimizer"}
    policy = RT1Policy(config).eval()
    agreement = bench._agreement(policy, 8, "cpu", HW)
    assert agreement["steps"] == 8 and set(agreement["fp32"]) == set(agreement["bf16"]) >= {"p50_ms", "p90_ms"}


def test_deploy_latency_rows_time_the_robot_path():
    # the deployed path of a CPU-sized RT-1 with the robot's cameras and joints; `hold` runs the model on
    # every 10th tick only, so its median tick is a small fraction of acting at every tick
    tiny = {k: v for k, v in TINY.items() if k not in ("device", "pretrained_backbone_weights")}
    every = bench._deploy_latency("cpu", 10, 2, **tiny)
    hold = bench._deploy_latency("cpu", 20, 2, history_stride_control="hold", **tiny)
    assert every["n"] == 10 and hold["n"] == 20
    for row in (every, hold):
        assert row["p50_ms"] <= row["p99_ms"]
        assert row["holds_30fps"] == (row["p99_ms"] <= 1e3 / 30) and row["holds_3hz"] == (row["p99_ms"] <= 1e3 / 3)
    assert hold["p50_ms"] < every["p50_ms"] / 2, (hold, every)


def test_linear_paths_are_timed_side_by_side(monkeypatch):
    """``select_action_linear`` and the deploy tick's ``every_tick_linear``: the oneDNN copy of the policy
    really takes oneDNN's inner product, the other ``nn.Linear``, whatever this CPU would choose."""
    from lerobot_rt1 import cpu_speed

    if not torch.backends.mkldnn.is_available():
        pytest.skip("torch built without oneDNN")
    reorders = []
    reorder = cpu_speed._reorder
    monkeypatch.setattr(cpu_speed, "_reorder", lambda *a: reorders.append(a) or reorder(*a))
    policy = RT1Policy(tiny_config(image_shape=(3, *HW), cpu_onednn_linear=False)).eval()
    row = bench._linear_compare(policy, lambda: torch.ones(64, 64) @ torch.ones(64, 64), 4, 1, HW)
    assert reorders
    assert {"onednn", "nn_linear", "floor"} <= set(row) and row["onednn"]["n"] == row["nn_linear"]["n"] == 4
    assert row["actions_equal"].endswith("/5") and row["speedup"] == round(
        row["nn_linear"]["p50_ms"] / row["onednn"]["p50_ms"], 3)
    tiny = {k: v for k, v in TINY.items() if k not in ("device", "pretrained_backbone_weights")}
    ticks = bench._deploy_latency("cpu", 3, 1, compare_linear=True, **tiny)
    assert set(ticks) == {"onednn", "nn_linear"} and ticks["onednn"]["n"] == ticks["nn_linear"]["n"] == 3
    assert set(bench._cpu_flags()) <= set(bench.CPU_FLAGS)


def test_commit_comparison_child_imports_the_checkout_it_is_given(tmp_path, monkeypatch, capsys):
    sys.path.insert(0, str(BENCHMARKS))
    import compare_commits

    root = BENCHMARKS.parent
    result = compare_commits.child(root, allocator=True, steps=1, batch_size=2)
    assert len(result["step_ms"]) == 1 and Path(result["package"]).resolve().is_relative_to(root)
    assert result["optimizer"] == "Adam fused"
    monkeypatch.setattr(sys, "argv", ["compare_commits.py", str(tmp_path)])
    with pytest.raises(SystemExit):
        compare_commits.main()
    assert capsys.readouterr().err.strip() == (f"compare_commits.py: error: {tmp_path}: not a checkout of this "
                                               "project (no lerobot_rt1/)")


def test_precision_section_times_both_precisions_and_each_acting_speedup(monkeypatch):
    """For each model size: training in fp32 and under bf16 autocast, acting in fp32, under autocast and without
    each acting speed-up, with the tokens each variant gives against fp32's; and its rows in the table."""
    tiny = {k: v for k, v in TINY.items() if k not in ("device", "pretrained_backbone_weights")}
    monkeypatch.setattr(bench, "MODEL_SIZES", {"tiny": ({**tiny, "image_size": HW}, HW, 3)})
    result = bench._precision_and_speedups("cpu", repeats=2, steps=4)["tiny"]
    assert {"fp32", "bf16_amp"} <= set(result["train"])
    act = result["act"]
    assert set(act) == {"steps", "fp32", "bf16_autocast", "fp32_no_batchnorm_folding", "fp32_no_onednn_linear"}
    assert act["fp32"]["n"] == act["bf16_autocast"]["n"] == 4 and act["fp32"]["tokens_equal"] == 1.0
    # the speed-ups change no token (up to float rounding on a near-tie, which random weights rarely give)
    assert min(act[f"fp32_no_{option}"]["tokens_equal"] for option in ("batchnorm_folding", "onednn_linear")) >= 0.9
    table = bench.markdown_table({"machine": {"device": "cpu", "name": "x", "torch_threads": 1, "torch": "t"},
                                  "peak_memory": {"rss_mb": 1}, "precision": {"tiny": result}})
    assert "tiny (48 px): training step fp32 / bf16 autocast" in table and "without / with batchnorm folding" in table
