"""End to end through LeRobot's own command lines and loaders, offline, on datasets built here."""

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from helpers import TASKS, lerobot_cli, make_dataset, train_args

from lerobot_rt1 import RT1Policy

pytestmark = pytest.mark.slow
EXAMPLES = Path(__file__).parents[1] / "examples"


def losses(log: str) -> list[float]:
    return [float(x) for x in re.findall(r"step:\S+ .*?loss:([0-9.]+)", log)]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A 4-step run on an image dataset with state and language, checkpoints at steps 2 and 4."""
    root = tmp_path_factory.mktemp("e2e")
    make_dataset(root / "ds", n_episodes=3, episode_length=8)
    log = lerobot_cli("lerobot-train", *train_args(root / "ds", root / "run", steps=4, save_freq=2))
    return root, log


def test_train_writes_lerobot_checkpoints(trained):
    root, log = trained
    assert len(losses(log)) == 4 and all(value > 0 for value in losses(log))
    model_dir = root / "run/checkpoints/000004/pretrained_model"
    for name in ("config.json", "model.safetensors", "train_config.json", "policy_preprocessor.json",
                 "policy_postprocessor.json", "policy_preprocessor_step_5_normalizer_processor.safetensors",
                 "policy_postprocessor_step_1_unnormalizer_processor.safetensors"):
        assert (model_dir / name).is_file(), name
    assert (root / "run/checkpoints/000002/training_state").is_dir()
    config = json.loads((model_dir / "config.json").read_text())
    assert config["type"] == "rt1" and config["n_obs_steps"] == 6
    # the policy's config and the run's say the same of the data (LeRobot writes train_config.json from it)
    policy = json.loads((model_dir / "train_config.json").read_text())["policy"]
    for field in ("dataset_fps", "dataset_tasks", "action_feature_names"):
        assert config[field] == policy[field], field
    assert config["dataset_fps"] == 10 and len(config["dataset_tasks"]) >= 1


def test_resume_continues_the_run(trained):
    root, _ = trained
    run = root / "resume_run"
    shutil.copytree(root / "run", run, symlinks=True)
    shutil.rmtree(run / "checkpoints/000004")  # as if the run had stopped after step 2
    (run / "checkpoints/last").unlink()
    (run / "checkpoints/last").symlink_to("000002")
    config = run / "checkpoints/000002/pretrained_model/train_config.json"
    cfg = json.loads(config.read_text())
    assert cfg["optimizer"]["type"] == "rt1_adam" and cfg["optimizer"]["fused"] is None  # parsed again on resume
    cfg["output_dir"] = str(run)
    config.write_text(json.dumps(cfg))
    log = lerobot_cli("lerobot-train", f"--config_path={config}", "--resume=true", "--steps=5")
    steps = re.findall(r"step:(\d+) smpl", log)
    assert steps == ["3", "4", "5"], steps  # continues at step 3, not from scratch
    assert (run / "checkpoints/000005/pretrained_model/model.safetensors").is_file()
    # With random layers (dropout, stochastic depth, random shift) the resumed masks differ (LeRobot
    # recreates the DataLoader iterator on resume, which draws one more number from the restored RNG),
    # so steps 3-4 only track the uninterrupted run (exactly equal without them: the test below).
    assert losses(log)[:2] == pytest.approx(losses(trained[1])[2:], abs=0.2)


def resume_from_step_2(run: Path) -> str:
    shutil.rmtree(run / "checkpoints/000004")
    (run / "checkpoints/last").unlink()
    (run / "checkpoints/last").symlink_to("000002")
    config = run / "checkpoints/000002/pretrained_model/train_config.json"
    return lerobot_cli("lerobot-train", f"--config_path={config}", "--resume=true")


def test_same_seed_same_losses_and_resume_matches_uninterrupted(trained):
    root, log = trained
    again = lerobot_cli("lerobot-train", *train_args(root / "ds", root / "same_seed", steps=4, save_freq=2))
    assert len(losses(log)) == 4 and losses(again) == losses(log)
    # Without random layers the resumed steps 3-4 are exactly the uninterrupted run's: weights, optimizer
    # state, learning-rate schedule and data order are restored.
    no_noise = ["--policy.dropout=0", "--policy.backbone_stochastic_depth=0", "--policy.random_shift=[0,0]"]
    schedule = ["--policy.optimizer_schedule=cosine", "--policy.scheduler_warmup_steps=1",
                "--policy.scheduler_decay_steps=3", "--policy.optimizer_lr=1e-3"]
    exact_log = lerobot_cli("lerobot-train", *train_args(root / "ds", root / "exact", steps=4, save_freq=2),
                            *no_noise, *schedule)
    exact = losses(exact_log)
    rates = [float(x) for x in re.findall(r"step:\S+ .*?lr:([0-9.e+-]+)", exact_log)]
    assert rates == pytest.approx([1e-3, 7.5e-4, 2.5e-4, 0.0], abs=1e-6), rates  # as logged, after each update
    saved = json.loads((root / "exact/checkpoints/000002/pretrained_model/train_config.json").read_text())
    assert saved["scheduler"]["type"] == "rt1_cosine_decay"
    resumed = resume_from_step_2(root / "exact")
    assert re.findall(r"step:(\d+) smpl", resumed) == ["3", "4"]
    assert losses(resumed) == exact[2:]


def test_finetune_from_policy_path(trained):
    root, _ = trained
    args = [a for a in train_args(root / "ds", root / "finetune", steps=2) if not a.startswith("--policy.type")]
    args = [a for a in args if not a.startswith(("--policy.vision", "--policy.pretrained", "--policy.image",
                                                 "--policy.num_", "--policy.dim", "--policy.head"))]
    start = root / "run/checkpoints/000004/pretrained_model"
    log = lerobot_cli("lerobot-train", f"--policy.path={start}", *args)
    assert len(losses(log)) == 2
    from safetensors.torch import load_file

    before = load_file(start / "model.safetensors")
    after = load_file(root / "finetune/checkpoints/000002/pretrained_model/model.safetensors")
    assert before.keys() == after.keys()
    # it started from the checkpoint's weights: two Adam steps of lr 1e-4 move a weight by at most ~2e-4
    # (a new initialisation would be off by ~0.1); BatchNorm's running statistics follow the batches
    moved = {k: (after[k] - before[k]).abs().max().item() for k in before
             if before[k].is_floating_point() and "running_" not in k}
    assert max(moved.values()) < 5e-4, sorted(moved.items(), key=lambda kv: -kv[1])[:3]
    assert any(v > 0 for v in moved.values())  # and it trained


def observation(batch_size=2):
    torch.manual_seed(0)
    return {
        "observation.images.cam": torch.rand(batch_size, 3, 48, 64),
        "observation.state": torch.randn(batch_size, 2),
        "task": [TASKS[0]] * batch_size,
    }


def rollout(policy, pre, post, steps=3):
    policy.reset()
    return torch.stack([post(policy.select_action(pre(observation()))) for _ in range(steps)])


def hub_cache_layout(model_dir: Path, cache: Path, repo_id: str) -> None:
    """The on-disk layout huggingface_hub uses for a downloaded model snapshot."""
    repo = cache / f"models--{repo_id.replace('/', '--')}"
    commit = "0123456789abcdef0123456789abcdef01234567"
    (repo / "refs").mkdir(parents=True)
    (repo / "refs/main").write_text(commit)
    shutil.copytree(model_dir, repo / "snapshots" / commit)


def test_reload_from_directory_and_hub_cache_gives_identical_actions(trained, tmp_path, monkeypatch):
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import make_pre_post_processors

    root, _ = trained
    model_dir = root / "run/checkpoints/000004/pretrained_model"
    policy = RT1Policy.from_pretrained(model_dir)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(model_dir))
    reference = rollout(policy, pre, post)
    assert reference.shape == (3, 2, 3) and reference.dtype == torch.float32

    # Same weights as written by training.
    from safetensors.torch import load_file
    saved = load_file(model_dir / "model.safetensors")
    assert all(torch.equal(saved[k], v) for k, v in policy.state_dict().items())

    cache = tmp_path / "hub"
    hub_cache_layout(model_dir, cache, "someone/rt1-tiny")
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setattr("huggingface_hub.constants.HF_HUB_CACHE", str(cache))
    monkeypatch.setattr("huggingface_hub.constants.HF_HUB_OFFLINE", True)
    hub_policy = RT1Policy.from_pretrained("someone/rt1-tiny", cache_dir=cache)
    cfg = PreTrainedConfig.from_pretrained("someone/rt1-tiny", cache_dir=cache)
    hub_pre, hub_post = make_pre_post_processors(cfg, pretrained_path="someone/rt1-tiny")
    assert torch.equal(rollout(hub_policy, hub_pre, hub_post), reference)


def test_video_two_cameras_no_state_other_action_dim(tmp_path):
    cams = ("observation.images.front", "observation.images.wrist")
    make_dataset(tmp_path / "vid", cameras=cams, state_dim=None, action_dim=5, video=True, n_episodes=2)
    log = lerobot_cli("lerobot-train", *train_args(tmp_path / "vid", tmp_path / "run", steps=2))
    assert len(losses(log)) == 2
    config = json.loads((tmp_path / "run/checkpoints/000002/pretrained_model/config.json").read_text())
    assert sorted(config["input_features"]) == sorted(cams) and config["output_features"]["action"]["shape"] == [5]


def state_logits(model_dir: Path) -> list[torch.Tensor]:
    """A checkpoint's first-step logits for one frame and instruction with two different states."""
    from lerobot.policies.factory import make_pre_post_processors

    policy = RT1Policy.from_pretrained(model_dir)
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(model_dir))
    frame = observation(batch_size=1)
    logits = []
    for state in (torch.zeros(1, 2), torch.full((1, 2), 3.0)):
        policy.reset()
        logits.append(policy.step_logits(pre({**frame, "observation.state": state})))
    return logits


def test_with_state_token(trained, tmp_path):
    root, _ = trained
    log = lerobot_cli("lerobot-train", *train_args(root / "ds", tmp_path / "run", steps=2), "--policy.use_state=true")
    assert len(losses(log)) == 2
    config = json.loads((tmp_path / "run/checkpoints/000002/pretrained_model/config.json").read_text())
    assert config["use_state"] is True
    # the state is a token the actions attend to: another state, other logits; without it, the same
    first, second = state_logits(tmp_path / "run/checkpoints/000002/pretrained_model")
    assert (first - second).abs().max() > 1e-4
    first, second = state_logits(root / "run/checkpoints/000004/pretrained_model")
    assert torch.equal(first, second)


def eval_info(output_dir: Path) -> dict:
    info = json.loads((output_dir / "eval_info.json").read_text())
    videos = list(output_dir.glob("videos/**/*.mp4"))
    assert videos, "lerobot-eval wrote no video"
    return info


TOOLS = Path(__file__).parent / "tools"


def test_pusht_record_train_eval_batched(tmp_path):
    """Record PushT, train with LeRobot's periodic evaluation, share through a Hub cache, and evaluate the
    shared repo id with two envs in one batch (the way a machine with 3+ cores runs lerobot-eval by
    default; its async env workers cannot import gym_pusht: --eval.use_async_envs=false, as the README
    says), checking the actions the envs were sent."""
    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    sys.path.insert(0, str(EXAMPLES))
    from record_pusht_demos import record

    record(tmp_path / "pusht", episodes=3, max_steps=15, seed=0)
    periodic_eval = ["--env.type=pusht", "--env_eval_freq=4", "--eval.n_episodes=1", "--eval.batch_size=1",
                     "--env.episode_length=4"]
    # with the agent's position as a state token: 8 steps at lr 1e-3 make the policy answer its state
    # (its image tokens are still nearly constant: a randomly initialised EfficientNet in eval mode)
    log = lerobot_cli("lerobot-train", *train_args(tmp_path / "pusht", tmp_path / "run", steps=8), *periodic_eval,
                      "--policy.use_state=true", "--policy.optimizer_lr=1e-3")
    overall = re.search(r"Suite overall aggregated: .*'pc_success': [0-9.]+, 'n_episodes': 1,", log)
    assert "Eval policy at step 4" in log and overall, log[-3000:]
    assert list((tmp_path / "run/eval/videos_step_000004").glob("**/*.mp4")), "periodic evaluation wrote no video"

    cache = tmp_path / "hub"
    hub_cache_layout(tmp_path / "run/checkpoints/000008/pretrained_model", cache, "someone/rt1-pusht")
    (tmp_path / "eval").mkdir()
    lerobot_cli(
        "python", str(TOOLS / "eval_actions.py"), "--policy.path=someone/rt1-pusht", "--policy.device=cpu",
        "--env.type=pusht", "--env.episode_length=8", "--eval.n_episodes=2", "--eval.batch_size=2",
        "--eval.use_async_envs=false", f"--output_dir={tmp_path / 'eval'}",
        env={"HF_HUB_CACHE": str(cache), "HF_HUB_OFFLINE": "1", "RT1_EVAL_LOG": str(tmp_path / "eval")},
    )
    info = eval_info(tmp_path / "eval")
    assert info["overall"]["n_episodes"] == 2
    [task] = info["per_task"]
    assert len(task["metrics"]["sum_rewards"]) == len(task["metrics"]["successes"]) == 2
    actions, states = np.load(tmp_path / "eval/actions.npy"), np.load(tmp_path / "eval/states.npy")
    assert actions.shape == (8, 2, 2) and states.shape == (8, 2, 2)
    # un-binned within the demonstrations' range (MIN_MAX bounds), and answering the observation: the
    # two envs start from other states and are sent other actions, and each env's actions change as it moves
    stats = LeRobotDataset("local/pusht", root=tmp_path / "pusht").meta.stats["action"]
    low, high = np.asarray(stats["min"]), np.asarray(stats["max"])
    inside = (actions >= low - 1e-3) & (actions <= high + 1e-3)
    assert inside.all(), (actions.min((0, 1)), actions.max((0, 1)), low, high)
    assert not np.allclose(states[0, 0], states[0, 1])
    assert not np.allclose(actions[0, 0], actions[0, 1])
    assert (actions[1:] != actions[:-1]).any(), "no env's action changed while it moved"


def test_multi_task_policy_in_an_env_without_language(tmp_path):
    """PushT gives no instruction: through the real lerobot-eval, a policy trained on two tasks names the
    route that works there (``--policy.instruction``), and runs with it."""
    from scheduling import lerobot_command

    make_dataset(tmp_path / "ds", cameras=("observation.image",), image_hw=(96, 96), action_dim=2, state_dim=2,
                 n_episodes=2, episode_length=4)
    lerobot_cli("lerobot-train", *train_args(tmp_path / "ds", tmp_path / "run", steps=1, batch_size=2))
    args = ["lerobot-eval", f"--policy.path={tmp_path / 'run/checkpoints/000001/pretrained_model'}",
            "--policy.device=cpu", "--env.type=pusht", "--env.episode_length=2", "--eval.n_episodes=1",
            "--eval.batch_size=1", "--eval.use_async_envs=false"]
    with pytest.raises(subprocess.CalledProcessError) as error:
        lerobot_command(*args, f"--output_dir={tmp_path / 'refused'}", timeout=600)
    assert re.search(r"trained on 2 tasks \('push the block to the left', 'push the block to the right'\)\. "
                     r'Give it one: --policy.instruction="\.\.\." \(lerobot-eval', error.value.output), (
        error.value.output[-3000:])
    lerobot_cli(*args, f"--policy.instruction={TASKS[0]}", f"--output_dir={tmp_path / 'eval'}")
    assert eval_info(tmp_path / "eval")["overall"]["n_episodes"] == 1


def test_aloha_eval_batched(tmp_path):
    make_dataset(tmp_path / "aloha", cameras=("observation.images.top",), image_hw=(480, 640), action_dim=14,
                 state_dim=14, n_episodes=2, episode_length=6)
    lerobot_cli("lerobot-train", *train_args(tmp_path / "aloha", tmp_path / "run", steps=1, batch_size=2))
    lerobot_cli(
        "lerobot-eval", f"--policy.path={tmp_path / 'run/checkpoints/000001/pretrained_model'}",
        "--policy.device=cpu", "--env.type=aloha", "--env.episode_length=3", "--eval.n_episodes=2",
        "--eval.batch_size=2", "--eval.use_async_envs=false", f"--output_dir={tmp_path / 'eval'}",
    )  # batched as on a multi-core machine, in-process (LeRobot's async workers cannot import gym_aloha)
    assert eval_info(tmp_path / "eval")["overall"]["n_episodes"] == 2


# MetaWorld (language tasks): record, train, lerobot-eval in
# tests/studies/test_metaworld_studies.py::test_metaworld_multitask_smoke.


def run_ranks(proc, psutil, limit_s: float = 600, teardown_s: float = 120) -> tuple[str, bool]:
    """The output of torchrun ``proc``, and whether a rank hung after LeRobot's "End of training": then, after
    ``teardown_s``, each rank prints its stacks (SIGUSR1) and is killed. A run that is not over in ``limit_s``
    fails the test."""
    import signal
    import threading
    import time

    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    start, ended_at = time.monotonic(), None

    def ranks():
        try:
            return psutil.Process(proc.pid).children(recursive=True)
        except psutil.NoSuchProcess:
            return []

    def kill(processes):
        for process in processes:
            try:
                process.kill()
            except psutil.NoSuchProcess:
                pass

    while proc.poll() is None:
        time.sleep(1)
        if ended_at is None and any("End of training" in line for line in lines):
            ended_at = time.monotonic()
        if ended_at is not None and time.monotonic() - ended_at > teardown_s:
            for rank in ranks():
                rank.send_signal(signal.SIGUSR1)
            time.sleep(3)
            kill([*ranks(), psutil.Process(proc.pid)])
            proc.wait()
            reader.join(10)
            return "".join(lines), True
        if time.monotonic() - start > limit_s:
            kill([*ranks(), psutil.Process(proc.pid)])  # torchrun starts each rank in a session of its own
            proc.wait()
            reader.join(10)
            raise AssertionError(f"torchrun did not finish in {limit_s} s:\n{''.join(lines)[-5000:]}")
    reader.join(10)
    return "".join(lines), False


@pytest.mark.parametrize("hangs_in", ["destroy_process_group", "somewhere_else"])
def test_a_rank_hanging_after_training_shows_where(hangs_in):
    # a launcher whose one rank prints LeRobot's last line, then never returns from `hangs_in`
    import subprocess

    import psutil

    rank = (f"import faulthandler, signal, time\nfaulthandler.register(signal.SIGUSR1, all_threads=True)\n"
            f"def {hangs_in}():\n    while True: time.sleep(0.1)\nprint('End of training', flush=True)\n{hangs_in}()")
    launcher = f"import subprocess, sys; sys.exit(subprocess.call([sys.executable, '-c', {rank!r}]))"
    proc = subprocess.Popen([sys.executable, "-c", launcher], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    out, teardown_hang = run_ranks(proc, psutil, limit_s=60, teardown_s=1)
    assert teardown_hang and f"in {hangs_in}" in out and "End of training" in out
    assert proc.poll() is not None


@pytest.mark.serial  # two ranks plus another test's load on two cores have stalled a step for minutes
def test_ddp_two_processes(tmp_path):
    """LeRobot's multi-process path (Accelerate over torch.distributed DDP), as two CPU processes with gloo.

    `accelerate launch --cpu --num_processes 2` starts a single process on a CPU-only machine with
    accelerate 1.16, so the two ranks are started with torchrun, which Accelerate picks up.
    """
    import os
    import subprocess

    import psutil  # an Accelerate dependency
    import scheduling

    # its own dataset: the module's `trained` run would be rebuilt for this serial test alone
    make_dataset(tmp_path / "ds", n_episodes=3, episode_length=8)
    torchrun = Path(sys.executable).parent / "torchrun"
    args = train_args(tmp_path / "ds", tmp_path / "ddp", steps=2, batch_size=2)
    # lerobot-train itself, each rank also saving its weights and batch after every update
    wrapper = Path(__file__).parent / "tools/ddp_rank_weights.py"
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "RT1_RANK_DIR": str(tmp_path)}
    proc = scheduling.popen([str(torchrun), "--standalone", "--nproc_per_node=2", str(wrapper), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    out, teardown_hang = run_ranks(proc, psutil)
    if teardown_hang:
        # torch's gloo teardown now and then never returns once training is over (pytorch/pytorch#75097):
        # tolerated there alone, with the ranks' stacks as evidence; the checks below still apply
        assert "in destroy_process_group" in out, f"a rank hung after training, elsewhere:\n{out[-8000:]}"
    else:
        assert proc.returncode == 0, out[-5000:]
    assert "Effective batch size: 2 x 2 = 4" in out
    assert len(losses(out)) == 2
    from safetensors.torch import load_file

    ranks = [torch.load(tmp_path / f"rank{r}.pt") for r in (0, 1)]
    assert [len(steps) for steps in ranks] == [2, 2]
    # DDP broadcasts rank 0's buffers at each forward, so BatchNorm's running statistics on rank 1 hold
    # its own last batch; every learned weight must be identical on both ranks after every step.
    learned = [k for k in ranks[0][0]["weights"] if "running_" not in k]
    for step in (0, 1):
        first, second = ranks[0][step], ranks[1][step]
        assert not torch.equal(first["actions"], second["actions"]), "both ranks were given the same samples"
        unequal = [k for k in learned if not torch.equal(first["weights"][k], second["weights"][k])]
        assert not unequal, f"step {step + 1}: ranks differ in {unequal[:3]}"
    moved = [k for k in learned if not torch.equal(ranks[0][0]["weights"][k], ranks[0][1]["weights"][k])]
    assert len(moved) > len(learned) // 2  # the second update changed the weights on both ranks alike
    saved = load_file(tmp_path / "ddp/checkpoints/000002/pretrained_model/model.safetensors")
    final = ranks[0][1]["weights"]
    assert saved.keys() == final.keys() and all(torch.equal(saved[k], final[k]) for k in saved)
