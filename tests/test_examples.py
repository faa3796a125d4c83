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
    # What `bash scripts/quickstart.sh` runs (MetaWorld button-press), with 2 demos, 2 steps, 1 episode.
    out = run("quickstart.py", f"--output-dir={tmp_path / 'qs'}", "--episodes=2", "--steps=2", "--eval-episodes=1")
    for stage in ("[1/4] Recording", "[2/4] Training", "[3/4] Evaluating", "[4/4] Drawing"):
        assert stage in out
    assert "picture:" in out and "checkpoint:" in out and "videos:" in out
    summary = json.loads((tmp_path / "qs/summary.json").read_text())
    assert summary["demonstrations"] == 2 and summary["steps"] == 2
    assert summary["eval_seeds"] == [10_000] and not set(summary["demonstration_seeds"]) & {10_000}
    assert len(summary["successes"]) == 1 and set(summary["wall"]) == {"record_s", "train_s", "eval_s", "total_s"}
    assert (tmp_path / "qs/quickstart.png").stat().st_size > 10_000
    card = (tmp_path / "qs/train/checkpoints/last/pretrained_model/README.md").read_text()
    assert "## Evaluation" in card and "button-press-topdown-v3" in card  # results added to the model card
    assert list((tmp_path / "qs/eval/videos").glob("**/*.mp4"))


def test_pusht_quickstart(tmp_path):
    out = run("pusht_quickstart.py", f"--output-dir={tmp_path / 'qs'}", "--episodes=3", "--max-steps=20",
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


def test_metaworld_results_without_act(tmp_path):
    # a study run with --skip-act: no ACT column, legend or wall time, rather than "nan% (0 ep)"
    import sys

    sys.path.insert(0, str(EXAMPLES))
    from metaworld_multitask import write_results

    check = {"max_steps": 5, "seeds": [10_000], "success": 1.0}
    results = {"tasks": ["reach-v3"], "instructions": {"reach-v3": "Reach a goal position"}, "steps": 2,
               "batch_size": 2, "rt1": {"train_wall_s": 60.0, "loss_curve": [(1, 5.0), (2, 4.0)],
                                        "loss_name": "token cross-entropy",
                                        "eval": {"reach-v3": {"success": 0.5, "episodes": 2}}},
               "language_swap": {"env_task": "reach-v3", "wrong_task": "drawer-close-v3", "right": check,
                                 "wrong": check},
               "seen_vs_unseen": {"task": "reach-v3", "seen": check, "unseen": check}}
    write_results(results, tmp_path, tmp_path / "res")
    table = (tmp_path / "res/results.md").read_text()
    assert "| task | instruction | RT-1 success |\n" in table and "ACT" not in table and "nan" not in table
    assert "| reach-v3 | Reach a goal position | 50% (2 ep) |" in table
    assert (tmp_path / "res/results.png").stat().st_size > 1000
