"""cpu_keep_freed_memory: the CPU training step stops faulting in fresh pages every step."""

import json
from pathlib import Path

from helpers import tiny_config

from lerobot_rt1 import RT1Config
from lerobot_rt1 import benchmark as bench


def test_keep_freed_memory_is_a_saved_default(tmp_path):
    assert RT1Config(device="cpu").cpu_keep_freed_memory is True
    tiny_config(cpu_keep_freed_memory=False)._save_pretrained(tmp_path)
    assert json.loads((tmp_path / "config.json").read_text())["cpu_keep_freed_memory"] is False


def test_keep_freed_memory_removes_the_page_faults_of_each_training_step():
    # each variant in its own process (the mallopt settings are process-wide), CPU-sized RT-1 at the
    # benchmark's batch 16 (at batch 4 glibc's own threshold sometimes settles and the faults vanish)
    rows = bench._children_compare({"glibc_default": {"cpu_keep_freed_memory": False}, "keep_freed_memory": {}},
                                   rounds=1, steps=2, batch_size=16)
    default, keep = rows["glibc_default"], rows["keep_freed_memory"]
    assert not default["in_effect"] and keep["in_effect"]
    assert default["page_faults_per_step"] > 5_000, default  # glibc hands the step's memory back each time
    assert keep["page_faults_per_step"] < default["page_faults_per_step"] / 10, rows
    assert default["step_ms"] > 0 and keep["step_ms"] > 0 and keep["speedup"] > 0


def test_markdown_table_of_one_section():
    # the committed CPU-sized-training-only result (`--sections train_metaworld_cpu`) and the full one
    results = Path(__file__).parents[1] / "results"
    part = bench.markdown_table(json.loads((results / "benchmark_cpu_train.json").read_text()))
    assert part.startswith("RT-1 on cpu") and "glibc's default malloc" in part and "select_action" not in part
    assert "torch's default Adam / fused Adam" in part
    amd = bench.markdown_table(json.loads((results / "benchmark_cpu_train_amd.json").read_text()))
    assert "tap-by-tap depthwise weight gradient" in amd and "the speed-ups off / on" in amd
    assert "(1.22x); page faults" in amd  # the allocator row of the newer layout (speed-up per variant)
    full = bench.markdown_table(json.loads((results / "benchmark_cpu.json").read_text()))
    assert full.startswith("Full-size RT-1") and "`select_action` p50" in full and "full size, batch 2" in full
