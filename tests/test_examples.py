"""The examples run as documented (CI-sized arguments)."""

import json
import sys
from pathlib import Path

import pytest

from lerobot_rt1 import scheduling

pytestmark = pytest.mark.slow
EXAMPLES = Path(__file__).parents[1] / "examples"


def run(script: str, *args: str, timeout: int = 900) -> str:
    proc = scheduling.run([sys.executable, str(EXAMPLES / script), *args], capture_output=True, text=True,
                          timeout=timeout, env={**__import__("os").environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"})
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-5000:]
    return out


def test_quickstart_main_job(tmp_path):
    # The script `bash scripts/quickstart.sh` runs, with fewer episodes and steps.
    out = run("quickstart.py", f"--output-dir={tmp_path / 'qs'}", "--episodes=3", "--max-steps=20",
              "--steps=3", "--eval-episodes=1", "--eval-length=5")
    assert "checkpoint:" in out and "videos:" in out
    assert (tmp_path / "qs/train/checkpoints/last/pretrained_model/model.safetensors").is_file()
    assert list((tmp_path / "qs/eval/videos").glob("**/*.mp4"))


def test_metaworld_multitask_smoke(tmp_path):
    run("metaworld_multitask.py", f"--out={tmp_path / 'mw'}", f"--results={tmp_path / 'res'}", "--tasks", "reach-v3",
        "--episodes=2", "--size=64", "--steps=2", "--batch-size=2", "--eval-episodes=1", "--eval-length=5")
    results = json.loads((tmp_path / "res/results.json").read_text())
    assert results["recording"]["tasks"]["reach-v3"]["episodes"] == 2
    assert len(results["recording"]["tasks"]["reach-v3"]["seeds"]) == 2
    swap, seen = results["language_swap"], results["seen_vs_unseen"]
    assert swap["env_task"] == "reach-v3" and swap["wrong_task"] != "reach-v3"
    assert swap["right"]["instruction"] != swap["wrong"]["instruction"]
    assert seen["seen"]["seeds"] == results["recording"]["tasks"]["reach-v3"]["seeds"][:1]
    assert seen["unseen"]["seeds"] == [10_000]
    for check in (swap["right"], swap["wrong"], seen["seen"], seen["unseen"]):
        assert check["max_steps"] == 5 and 0.0 <= check["success"] <= 1.0
    for name in ("rt1", "act"):
        assert results[name]["eval"]["reach-v3"]["episodes"] == 1
        assert len(results[name]["loss_curve"]) >= 1
    assert (tmp_path / "res/results.png").stat().st_size > 1000
    assert (tmp_path / "res/frames_rt1_2_reach-v3.jpg").stat().st_size > 1000  # first/last eval frames
    assert "| reach-v3 |" in (tmp_path / "res/results.md").read_text()


def test_rt1_data_contract_and_load_pretrained(tmp_path):
    out = run("rt1_data_contract.py", f"--out={tmp_path / 'c'}", "--episodes=3", "--length=6", "--steps=2")
    assert "token_accuracy" in out and "mode_accuracy" in out
    checkpoint = tmp_path / "c/train/checkpoints/last/pretrained_model"
    config = json.loads((checkpoint / "config.json").read_text())
    assert config["discrete_action_dims"] == [0] and config["output_features"]["action"]["shape"] == [11]
    loaded = run("load_pretrained.py", str(checkpoint), "--steps=2")
    assert "11-d actions" in loaded and "step 1: action" in loaded
