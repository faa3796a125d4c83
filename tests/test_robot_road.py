"""From a robot's 30 fps recording to the robot: record, `lerobot-train` with RT-1's spaced history,
`lerobot-rollout` (base and episodic recording) and LeRobot's async inference, on a simulated SO-100
installed as a LeRobot robot plugin (tests/robot_plugin)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from helpers import TINY_CLI, lerobot_cli
from scheduling import preserve_scheduling

pytestmark = pytest.mark.slow
TASKS = ("move the arm to the left", "move the arm to the right")
JOINTS = ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper"]


SIM_ROBOT = str(Path(__file__).parent / "tools/with_sim_robot.py")  # LeRobot's command lines with the arm registered
ROLLOUT = (SIM_ROBOT, "lerobot.scripts.lerobot_rollout")
LENGTH, WINDOW = 30, 3  # episodes of 30 frames; 3 history frames 10 apart span 21 of them


def record_sim_robot(root: Path, episodes: int = 2, length: int = LENGTH, fps: int = 30):
    """A LeRobotDataset shaped as `lerobot-record` writes one for an SO-100 with `front` and `wrist` cameras
    (video), recorded from the simulated arm driven toward a task-dependent pose."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.utils.feature_utils import build_dataset_frame, hw_to_dataset_features
    from lerobot_robot_rt1_sim import SimSO100, SimSO100Config

    robot = SimSO100(SimSO100Config(seed=0))
    features = {**hw_to_dataset_features(robot.action_features, "action"),
                **hw_to_dataset_features(robot.observation_features, "observation")}
    dataset = LeRobotDataset.create("local/" + root.name, fps, root=root, robot_type=robot.name, features=features,
                                    use_videos=True)
    robot.connect()
    for episode in range(episodes):
        task = TASKS[episode % 2]
        goal = {n: (-60.0 if episode % 2 == 0 else 60.0) if n == "shoulder_pan" else 20.0 for n in JOINTS}
        goal["gripper"] = 50.0
        for _ in range(length):
            observation = robot.get_observation()
            action = {f"{n}.pos": observation[f"{n}.pos"] + 0.3 * (goal[n] - observation[f"{n}.pos"]) for n in JOINTS}
            robot.send_action(action)
            frame = {**build_dataset_frame(features, observation, "observation"),
                     **build_dataset_frame(features, action, "action"), "task": task}
            dataset.add_frame(frame)
        with preserve_scheduling():
            dataset.save_episode()
    with preserve_scheduling():
        dataset.finalize()
    return dataset


@pytest.fixture(scope="module")
def robot_checkpoint(tmp_path_factory):
    root = tmp_path_factory.mktemp("robot")
    record_sim_robot(root / "so100")
    log = lerobot_cli(
        "lerobot-train", "--policy.type=rt1", "--dataset.repo_id=local/so100", f"--dataset.root={root / 'so100'}",
        "--dataset.video_backend=pyav", "--policy.device=cpu", "--policy.push_to_hub=false", *TINY_CLI,
        f"--policy.n_obs_steps={WINDOW}", "--policy.history_stride=10", "--steps=2", "--batch_size=2",
        "--num_workers=0", "--save_freq=2",
        "--log_freq=1", f"--output_dir={root / 'run'}",
    )
    return root, root / "run/checkpoints/000002/pretrained_model", log


def test_train_on_a_30fps_recording_with_spaced_history(robot_checkpoint):
    _, checkpoint, log = robot_checkpoint
    config = json.loads((checkpoint / "config.json").read_text())
    assert config["history_stride"] == 10 and config["dataset_fps"] == 30.0
    assert sorted(config["dataset_tasks"]) == sorted(TASKS)
    assert sorted(config["input_features"]) == ["observation.images.front", "observation.images.wrist",
                                                "observation.state"]
    assert len(re.findall(r"step:\S+ .*?loss:", log)) == 2


def test_training_windows_hold_frames_ten_apart(robot_checkpoint):
    # the frames LeRobot loads for one training sample, with the delta timestamps lerobot-train gives it
    # for this policy: 0, 10 and 20 frames back within the episode, padding only before its start
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    import lerobot_rt1  # noqa: F401

    root, checkpoint, _ = robot_checkpoint
    config = PreTrainedConfig.from_pretrained(checkpoint)
    meta = LeRobotDatasetMetadata("local/so100", root=root / "so100")
    deltas = resolve_delta_timestamps(config, meta)
    dataset = LeRobotDataset("local/so100", root=root / "so100", delta_timestamps=deltas, video_backend="pyav")
    plain = LeRobotDataset("local/so100", root=root / "so100", video_backend="pyav")
    states = np.stack([plain[i]["observation.state"].numpy() for i in range(LENGTH)])  # episode 0
    for index in (LENGTH - 1, 15):
        item = dataset[index]
        want = [max(index - k, 0) for k in (20, 10, 0)]
        np.testing.assert_allclose(item["observation.state"].numpy(), states[want], atol=1e-6)
        assert item["action_is_pad"].tolist() == [index - k < 0 for k in (20, 10, 0)]


def assert_unbinned_actions(root: Path, actions: np.ndarray) -> None:
    """Every action value is a bin centre of RT-1's 256 uniform bins mapped back to the recording's own
    range (MIN_MAX): what the postprocessor sends, not a normalized value, which lies on [-1, 1]'s grid."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    stats = LeRobotDatasetMetadata("local/so100", root=root / "so100").stats["action"]
    low, high = np.asarray(stats["min"]), np.asarray(stats["max"])
    assert (high - low > 1.0).all()  # (so that the two grids differ)
    bins = ((actions - low) / (high - low) * 2 - 1 + 1) * 128 - 0.5
    np.testing.assert_allclose(bins, np.round(bins), atol=2e-3)
    assert ((bins > -0.5) & (bins < 255.5)).all()


def read_actions(log: Path) -> np.ndarray:
    rows = [json.loads(line)["action"] for line in log.read_text().splitlines()]
    return np.array([[row[f"{n}.pos"] for n in JOINTS] for row in rows])


def rollout_args(checkpoint: Path, action_log: Path, *extra: str) -> list[str]:
    return [f"--policy.path={checkpoint}", "--robot.type=rt1_sim_so100", f"--robot.action_log={action_log}",
            "--fps=30", "--device=cpu", "--play_sounds=false", "--return_to_initial_position=false", *extra]


def test_lerobot_rollout_base(robot_checkpoint, tmp_path):
    root, checkpoint, _ = robot_checkpoint
    log = lerobot_cli("python", *ROLLOUT, "--strategy.type=base", f"--task={TASKS[0]}", "--duration=3",
                      *rollout_args(checkpoint, tmp_path / "actions.jsonl"))
    assert "Rollout finished" in log
    actions = read_actions(tmp_path / "actions.jsonl")
    assert len(actions) >= 1, log[-3000:]
    assert_unbinned_actions(root, actions)


@pytest.mark.parametrize("robot, task, message", [
    (["--robot.camera_names=[front]"], TASKS[0], r"trained with cameras \['observation.images.front', "
     r"'observation.images.wrist'\]; the observation has \['observation.images.front'\]"),
    ([], None, r"No instruction .* trained on 2 tasks \('move the arm to the left', 'move the arm to the right'\)"),
])
def test_rollout_refuses_another_robot_or_no_task(robot_checkpoint, tmp_path, robot, task, message):
    import subprocess

    from scheduling import lerobot_command

    _, checkpoint, _ = robot_checkpoint
    args = ["--strategy.type=base", "--duration=2", *rollout_args(checkpoint, tmp_path / "a.jsonl", *robot)]
    with pytest.raises(subprocess.CalledProcessError) as error:
        lerobot_command("python", *ROLLOUT, *args, *([f"--task={task}"] if task else []), timeout=300)
    assert re.search(message, error.value.output), error.value.output[-3000:]
    assert not (tmp_path / "a.jsonl").exists()  # refused before any action reached the robot


def test_the_preprocessor_names_a_robot_with_other_joints(robot_checkpoint):
    import torch
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_rt1 import RT1Policy

    _, checkpoint, _ = robot_checkpoint
    policy = RT1Policy.from_pretrained(checkpoint)
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    frame = torch.rand(3, 480, 640)
    observation = {"observation.images.front": frame, "observation.images.wrist": frame, "task": TASKS[0]}
    with pytest.raises(ValueError, match=r"`observation.state` has 5 values; the policy was trained with 6"):
        pre({**observation, "observation.state": torch.zeros(5)})
    pre({**observation, "observation.state": torch.zeros(6)})


def test_lerobot_rollout_episodic_records_the_policys_actions(robot_checkpoint, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, checkpoint, _ = robot_checkpoint
    lerobot_cli(
        "python", *ROLLOUT, "--strategy.type=episodic", "--dataset.repo_id=local/rollout_rt1",
        f"--dataset.root={tmp_path / 'rollout'}", f"--dataset.single_task={TASKS[1]}", "--dataset.num_episodes=1",
        "--dataset.episode_time_s=6", "--dataset.reset_time_s=0", "--dataset.push_to_hub=false",
        *rollout_args(checkpoint, tmp_path / "actions.jsonl"),
    )
    sent = read_actions(tmp_path / "actions.jsonl")
    dataset = LeRobotDataset("local/rollout_rt1", root=tmp_path / "rollout", video_backend="pyav")
    # 6 s: at least 3 ticks even on a busy 2-core host (one tick costs ~0.1 s idle, ~1 s with both cores taken)
    assert dataset.meta.total_episodes == 1 and dataset.num_frames == len(sent) >= 3
    frames = [dataset[i] for i in range(dataset.num_frames)]
    recorded = np.stack([f["action"].numpy() for f in frames])
    np.testing.assert_allclose(recorded, sent, atol=1e-4)  # the policy's actions, as the robot was sent them
    state = np.stack([f["observation.state"].numpy() for f in frames])
    np.testing.assert_allclose(state[1:], sent[:-1], atol=1e-4)  # and the arm followed them
    assert {f["task"] for f in frames} == {TASKS[1]}
    assert frames[0]["observation.images.front"].shape == frames[0]["observation.images.wrist"].shape == (3, 480, 640)
    assert_unbinned_actions(root, recorded)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(path: Path, pattern: str, seconds: float) -> re.Match | None:
    import time

    end = time.time() + seconds
    while time.time() < end:
        found = re.search(pattern, path.read_text(errors="replace")) if path.exists() else None
        if found:
            return found
        time.sleep(0.5)
    return None


def _start(cmd: list[str], log: Path, **extra_env: str):
    import os
    import subprocess
    import sys

    import scheduling

    env = {**os.environ, **scheduling.CPU_TRAINING_ENV, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", **extra_env}
    # run in the log's folder: LeRobot's server and client write their own logs under ./logs
    return scheduling.popen([sys.executable, *cmd], stdout=open(log, "w"), stderr=subprocess.STDOUT, env=env,
                            cwd=log.parent)


def _stop(*procs) -> None:
    for proc in procs:
        proc.kill()
        proc.wait()


def test_async_inference_serves_rt1_to_a_robot_client(robot_checkpoint, tmp_path):
    """LeRobot's policy server (through lerobot_rt1.policy_server) and robot client on the loopback
    address: the 30 fps / history_stride=10 checkpoint served at 3 Hz, one action per observation."""
    root, checkpoint, _ = robot_checkpoint
    port = _free_port()
    server_log, client_log, actions = tmp_path / "server.log", tmp_path / "client.log", tmp_path / "actions.jsonl"
    served = tmp_path / "served.jsonl"
    server = _start([str(Path(__file__).parent / "tools/recording_policy_server.py"), "--host=127.0.0.1",
                     f"--port={port}", "--fps=3"], server_log, RT1_SERVED_LOG=str(served))
    client = None
    try:
        assert _wait_for(server_log, "RT-1 policy server started", 120), server_log.read_text()[-3000:]
        client = _start([SIM_ROBOT, "lerobot.async_inference.robot_client", "--robot.type=rt1_sim_so100",
                         f"--robot.action_log={actions}", "--policy_type=rt1",
                         f"--pretrained_name_or_path={checkpoint}",
                         "--policy_device=cpu", "--client_device=cpu", "--actions_per_chunk=1", f"--task={TASKS[0]}",
                         "--fps=3", f"--server_address=127.0.0.1:{port}"], client_log)
        done = _wait_for(server_log, r"Observation (?:[5-9]|\d\d+) \| Total time", 180)
        assert done, f"server:\n{server_log.read_text()[-3000:]}\nclient:\n{client_log.read_text()[-3000:]}"
    finally:
        _stop(*[p for p in (client, server) if p is not None])
    text = server_log.read_text()
    assert "RT-1 at 3 Hz: a history frame every 1 observation(s)" in text
    latencies = [float(ms) for ms in re.findall(r"Observation \d+ \| Total time: ([0-9.]+)ms", text)]
    sent = read_actions(actions)
    print(f"async inference: {len(latencies)} observations served, per-action latency p50 "
          f"{np.median(latencies):.1f} ms, max {max(latencies):.1f} ms; {len(sent)} actions reached the robot")
    assert len(latencies) >= 5 and len(sent) >= 3
    assert_unbinned_actions(root, sent)
    # what the robot performed is what the policy chose, in order: each served action answers the
    # observation after the action it follows, and the client performed them (the last ones may still
    # have been queued when the processes were stopped)
    chosen = [json.loads(line) for line in served.read_text().splitlines()]
    assert [c["timestep"] for c in chosen] == [c["observation"] + 1 for c in chosen]
    chosen_actions = np.array([c["action"] for c in sorted(chosen, key=lambda c: c["timestep"])])
    assert len(sent) <= len(chosen_actions)
    np.testing.assert_allclose(sent, chosen_actions[: len(sent)], atol=1e-4)
    assert not (Path.cwd() / "logs").exists() or not any((Path.cwd() / "logs").iterdir())


def test_policy_server_sets_the_history_for_its_fps_and_refuses_one_that_breaks_it(robot_checkpoint,
                                                                                   lerobot_policy_server):
    """In process: the server's policy instructions and action numbering for the 30 fps, stride-10 checkpoint."""
    import pickle
    from types import SimpleNamespace

    import torch
    from lerobot.async_inference.configs import PolicyServerConfig
    from lerobot.async_inference.helpers import RemotePolicyConfig

    from lerobot_rt1.policy_server import _server_class

    _, checkpoint, _ = robot_checkpoint
    specs = RemotePolicyConfig("rt1", str(checkpoint), lerobot_features={}, actions_per_chunk=1)
    request, context = SimpleNamespace(data=pickle.dumps(specs)), SimpleNamespace(peer=lambda: "test-client")
    with pytest.raises(ValueError, match=r"0.333 s apart \(30 fps data, history_stride=10\); at 4 Hz"):
        _server_class()(PolicyServerConfig(fps=4)).SendPolicyInstructions(request, context)
    server = _server_class()(PolicyServerConfig(fps=30))
    server.SendPolicyInstructions(request, context)
    assert server.policy.stride == 10 and server.policy.history.stride == 10
    # the action answering the observation taken after action 7 is action 8, one tick later
    [action] = server._time_action_chunk(100.0, [torch.zeros(6)], 7)
    assert action.get_timestep() == 8 and action.get_timestamp() == pytest.approx(100.0 + 1 / 30)
