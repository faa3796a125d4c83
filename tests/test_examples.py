"""The examples (``examples/``) run as documented, at CI size."""

import json
import sys
from pathlib import Path

import pytest
from scheduling import lerobot_command

pytestmark = pytest.mark.slow
EXAMPLES = Path(__file__).parents[1] / "examples"


def run(script: str, *args: str, timeout: int = 900) -> str:
    """An example in a subprocess, as documented; its output, which holds no traceback (LeRobot's torchcodec
    warning on a machine without FFmpeg included: one line)."""
    out = lerobot_command("python", str(EXAMPLES / script), *args, timeout=timeout)
    assert "Traceback" not in out, out[-3000:]
    return out


def test_quickstart_main_job(tmp_path):
    # What `bash scripts/quickstart.sh` runs (MetaWorld button-press), with 2 demos, 2 steps, 1 episode of at
    # most 5 steps (the README's command runs plain lerobot-eval, 500 steps).
    out = run("quickstart.py", f"--output-dir={tmp_path / 'qs'}", "--episodes=2", "--steps=2", "--eval-episodes=1",
              "--eval-max-steps=5")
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


def test_metaworld_eval_frames():
    # the patched env: videos get the observation's own frame (equal to a fresh render), the policy the
    # recorder's resize of it, and episodes the cap
    import numpy as np
    from lerobot.envs.metaworld import MetaworldEnv

    sys.path.insert(0, str(EXAMPLES))
    from metaworld_eval import patch_metaworld_env, restore_metaworld_env
    from record_metaworld_demos import render_without_shadows, resize, set_render

    try:
        patch_metaworld_env(max_episode_steps=7, observation_size=64)
        env = MetaworldEnv(task="reach-v3", obs_type="pixels_agent_pos")
        obs, _ = env.reset(seed=3)
        assert env._max_episode_steps == 7 and env.observation_space["pixels"].shape == (64, 64, 3)
        for _ in range(3):
            obs, *_ = env.step(env.action_space.sample())
        frame = env.render()
        fresh = np.flip(env._env.render(), (0, 1))
        assert frame.shape == (480, 480, 3) and np.array_equal(frame, fresh), "video frame differs from a render"
        assert obs["pixels"].shape == (64, 64, 3) and np.array_equal(obs["pixels"], resize(fresh, 64))
        env.close()
        patch_metaworld_env(max_episode_steps=7, observation_size=64, crop=(80, 100, 320, 320))
        env = MetaworldEnv(task="reach-v3", obs_type="pixels_agent_pos")
        obs, _ = env.reset(seed=3)
        window = np.flip(env._env.render(), (0, 1))[80:400, 100:420]
        assert np.array_equal(obs["pixels"], resize(window, 64)), "the crop is not the recorder's"
        env.close()
        # without shadows: the frames the recorder's --no-shadows stores (same scene, other pixels)
        patch_metaworld_env(shadows=False)
        env = MetaworldEnv(task="reach-v3", obs_type="pixels_agent_pos")
        plain, _ = env.reset(seed=3)
        import mujoco

        plain_frame = np.flip(env._env.render(), (0, 1))
        flags = env._env.mujoco_renderer._get_viewer("rgb_array").scn.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 1  # LeRobot's look
        lit = np.flip(env._env.render(), (0, 1))
        assert not np.array_equal(lit, plain_frame) and np.abs(lit.astype(int) - plain_frame).mean() < 40
        env.close()
        restore_metaworld_env()
        recorder_env = MetaworldEnv(task="reach-v3", obs_type="pixels_agent_pos")  # LeRobot's, as the recorder sets it
        render_without_shadows(recorder_env)
        recorded, _ = recorder_env.reset(seed=3)
        recorder_env.close()
        assert np.array_equal(plain["pixels"], recorded["pixels"])
        # shadows only (no reflections, no multisampling), from a smaller shadow map: the recorder's
        # --no-reflections --no-multisampling --shadow-size. One env at a time: MuJoCo renderers alive in one
        # process draw into the newest one's GL buffers (its samples and shadow map)
        patch_metaworld_env(reflections=False, multisampling=False, shadow_size=1024)
        env = MetaworldEnv(task="reach-v3", obs_type="pixels_agent_pos")
        shaded, _ = env.reset(seed=3)
        flags = env._env.mujoco_renderer._get_viewer("rgb_array").scn.flags
        assert flags[mujoco.mjtRndFlag.mjRND_SHADOW] == 1 and flags[mujoco.mjtRndFlag.mjRND_REFLECTION] == 0
        assert env._env.model.vis.quality.offsamples == 0 and env._env.model.vis.quality.shadowsize == 1024
        env.close()
        restore_metaworld_env()  # the recorder's envs are LeRobot's own

        def recorders_first_frame(**render):
            recorder_env = MetaworldEnv(task="reach-v3", obs_type="pixels_agent_pos")
            set_render(recorder_env, **render)
            recorded, _ = recorder_env.reset(seed=3)
            recorder_env.close()
            return recorded["pixels"]

        only_shadows = {"shadows": True, "reflections": False, "multisampling": False}
        assert np.array_equal(shaded["pixels"], recorders_first_frame(**only_shadows, shadow_size=1024))
        sharper = recorders_first_frame(**only_shadows)  # MetaWorld's 4096-texel map
        assert not np.array_equal(sharper, shaded["pixels"])  # the same shadows, other texels
        assert np.abs(sharper.astype(int) - shaded["pixels"]).mean() < 1
        with pytest.raises(ValueError, match="only with shadows on"):
            set_render(env, shadows=False, shadow_size=1024)
    finally:
        restore_metaworld_env()
    with pytest.raises(ValueError, match=r"\(200, 0, 320, 320\) does not fit in a frame of shape \(480, 480, 3\)"):
        resize(fresh, 64, (200, 0, 320, 320))  # a crop past the frame's edge
    restored = MetaworldEnv(task="reach-v3", obs_type="pixels_agent_pos")
    assert restored._max_episode_steps != 7 and restored.observation_space["pixels"].shape == (480, 480, 3)
    restored.close()


def test_record_metaworld_extend_and_continue(tmp_path, monkeypatch):
    # a recording topped up from a copy of an older one keeps its demonstrations and continues its seeds;
    # stopped with an episode written after its last snapshot, it continues from that snapshot
    import gc

    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    sys.path.insert(0, str(EXAMPLES))
    import record_metaworld_demos as rec

    tasks = ["reach-v3", "drawer-close-v3"]
    run("record_metaworld_demos.py", f"--root={tmp_path / 'old'}", "--episodes=1", "--tasks", *tasks, "--size=32",
        "--max-steps=150")
    old = json.loads((tmp_path / "old/recording_summary.json").read_text())

    class Stopped(Exception):
        pass

    real_save, saved = LeRobotDataset.save_episode, []

    def save_then_stop(self, *args, **kwargs):
        real_save(self, *args, **kwargs)
        saved.append(True)
        if len(saved) == 2:  # the second new episode is on disk, not yet in a snapshot
            raise Stopped

    counts = {"reach-v3": 3, "drawer-close-v3": 1}
    args = (tmp_path / "new", tasks, counts, 32)
    kwargs = {"max_steps": 150, "seed": 0, "extend": tmp_path / "old", "snapshot_every": 1, "verbose": False}
    monkeypatch.setattr(LeRobotDataset, "save_episode", save_then_stop)
    with pytest.raises(Stopped):
        rec.record(*args, **kwargs)
    monkeypatch.setattr(LeRobotDataset, "save_episode", real_save)
    gc.collect()  # (the stopped writer's clean-up runs now, not inside the continued recording)
    snapshot = json.loads((rec.snapshot_dir(tmp_path / "new") / "recording_summary.json").read_text())
    assert snapshot["tasks"]["reach-v3"]["seeds"] == old["tasks"]["reach-v3"]["seeds"] + [1]
    assert not (tmp_path / "new/recording_summary.json").exists()
    new = rec.record(*args, **kwargs)  # the same call continues it
    assert new["resumed"] == 1 and not rec.snapshot_dir(tmp_path / "new").exists()
    assert new["tasks"]["reach-v3"]["seeds"] == old["tasks"]["reach-v3"]["seeds"] + [1, 2]
    assert new["tasks"]["drawer-close-v3"] == old["tasks"]["drawer-close-v3"]
    assert new["extends"]["episodes"] == {"reach-v3": 1, "drawer-close-v3": 1} and new["wall_s"] > old["wall_s"]
    assert json.loads((tmp_path / "new/recording_summary.json").read_text()) == new
    old_ds, new_ds = (LeRobotDataset(f"local/{n}", root=tmp_path / n) for n in ("old", "new"))
    assert (new_ds.meta.total_episodes, old_ds.meta.total_episodes) == (4, 2)  # the stopped episode once
    assert new_ds.meta.total_frames == new["frames"] == new_ds.num_frames and old_ds.num_frames == old["frames"]
    for i in range(old_ds.num_frames):
        a, b = old_ds[i], new_ds[i]
        assert all(np.array_equal(a[k].numpy(), b[k].numpy()) for k in ("observation.image", "action")), i
    assert new_ds[new_ds.num_frames - 1]["task"] == "Reach a goal position"
    with pytest.raises(ValueError, match="cannot be extended"):  # other settings than the source's
        rec.record(tmp_path / "bad", tasks, 1, 48, max_steps=150, seed=0, extend=tmp_path / "old")
    assert not (tmp_path / "bad").exists()
    with pytest.raises(ValueError, match="names a task that is not recorded"):
        rec.episode_counts(tasks, 1, ["push-v3=3"])


def test_record_with_action_noise_stores_the_clean_expert_action(tmp_path, monkeypatch):
    # DART: the executed position commands carry held Gaussian noise, the gripper and the stored action do not
    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    sys.path.insert(0, str(EXAMPLES))
    import record_metaworld_demos as rec

    noise = rec.ActionNoise(0.5, hold=3, seed=7)
    expert = np.array([0.1, -0.2, 0.3, 1.0], dtype=np.float32)
    executed = np.stack([noise(expert) for _ in range(6)])
    assert (executed[:3] == executed[0]).all() and not (executed[3] == executed[0]).all()  # held 3 steps
    assert (executed[:, 3] == 1.0).all() and np.abs(executed).max() <= 1  # gripper untouched, clipped
    assert not (executed[:, :3] == expert[:3]).all()
    stepped = []
    push = np.array([0.3, 0, 0, 0], dtype=np.float32)  # a jolt back and forth that the expert corrects

    def jolt(action):
        stepped.append(action.copy())
        return np.clip(action + push * (-1) ** len(stepped), -1, 1)

    monkeypatch.setattr(rec, "ActionNoise", lambda *a, **k: jolt)
    summary = rec.record(tmp_path / "noisy", ["reach-v3"], 1, 32, 150, 0, verbose=False, action_noise=0.2,
                         noise_hold=2)
    assert summary["action_noise"] == {"std": 0.2, "hold": 2}
    stored = LeRobotDataset("local/noisy", root=tmp_path / "noisy")
    actions = np.stack([stored[i]["action"].numpy() for i in range(len(stored))])
    np.testing.assert_array_equal(actions, np.stack(stepped))  # what the expert asked for is what is stored
    with pytest.raises(ValueError, match="action noise"):  # never continued or extended with other noise
        rec.record(tmp_path / "more", ["reach-v3"], 2, 32, 150, 0, verbose=False, extend=tmp_path / "noisy")


def test_record_stops_when_the_expert_keeps_failing(tmp_path):
    # an expert that cannot solve the task (here: one step to reach in) is not tried for ever
    sys.path.insert(0, str(EXAMPLES))
    import record_metaworld_demos as rec

    with pytest.raises(RuntimeError, match=r"failed 3 of 3 attempts of reach-v3 within 1 steps.*--max-failures"):
        rec.record(tmp_path / "hopeless", ["reach-v3"], 2, 32, 1, 0, verbose=False, max_failures=2)
    with pytest.raises(ValueError, match="exceed the 1000 seeds a task has"):
        rec.record(tmp_path / "many", ["reach-v3"], 400, 32, 1, 0, verbose=False, max_failures=700)
    assert not (tmp_path / "many").exists()


def test_rt1_data_contract_and_load_pretrained(tmp_path):
    out = run("rt1_data_contract.py", f"--out={tmp_path / 'c'}", "--episodes=3", "--length=6", "--steps=2")
    assert "token_accuracy" in out and "mode_accuracy" in out
    checkpoint = tmp_path / "c/train/checkpoints/last/pretrained_model"
    config = json.loads((checkpoint / "config.json").read_text())
    assert config["discrete_action_dims"] == [0] and config["output_features"]["action"]["shape"] == [11]
    loaded = run("load_pretrained.py", str(checkpoint), "--steps=2")
    assert "11-d actions" in loaded and "step 1: action" in loaded

