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

from lerobot_rt1.scheduling import preserve_scheduling

pytestmark = pytest.mark.slow
TASKS = ("move the arm to the left", "move the arm to the right")
JOINTS = ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper"]


def record_sim_robot(root: Path, episodes: int = 2, length: int = 24, fps: int = 30):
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
        "--policy.history_stride=10", "--steps=2", "--batch_size=2", "--num_workers=0", "--save_freq=2",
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


def action_range(root: Path) -> tuple[np.ndarray, np.ndarray]:
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    stats = LeRobotDatasetMetadata("local/so100", root=root / "so100").stats["action"]
    return np.asarray(stats["min"]), np.asarray(stats["max"])


def read_actions(log: Path) -> np.ndarray:
    rows = [json.loads(line)["action"] for line in log.read_text().splitlines()]
    return np.array([[row[f"{n}.pos"] for n in JOINTS] for row in rows])


def rollout_args(checkpoint: Path, action_log: Path, *extra: str) -> list[str]:
    return [f"--policy.path={checkpoint}", "--robot.type=rt1_sim_so100", f"--robot.action_log={action_log}",
            "--fps=30", "--device=cpu", "--play_sounds=false", "--return_to_initial_position=false", *extra]


def test_lerobot_rollout_base(robot_checkpoint, tmp_path):
    root, checkpoint, _ = robot_checkpoint
    log = lerobot_cli("lerobot-rollout", "--strategy.type=base", f"--task={TASKS[0]}", "--duration=3",
                      *rollout_args(checkpoint, tmp_path / "actions.jsonl"))
    assert "Rollout finished" in log
    actions = read_actions(tmp_path / "actions.jsonl")
    assert len(actions) >= 6, log[-3000:]  # 3 s at up to 30 Hz (a busy 2-core host: 10-15 Hz)
    low, high = action_range(root)
    assert ((actions >= low - 1e-3) & (actions <= high + 1e-3)).all()  # un-binned within the recording's range


@pytest.mark.parametrize("robot, task, message", [
    (["--robot.camera_names=[front]"], TASKS[0], r"trained with cameras \['observation.images.front', "
     r"'observation.images.wrist'\]; the observation has \['observation.images.front'\]"),
    ([], None, r"No instruction .* trained on 2 tasks \('move the arm to the left', 'move the arm to the right'\)"),
])
def test_rollout_refuses_another_robot_or_no_task(robot_checkpoint, tmp_path, robot, task, message):
    import subprocess

    from lerobot_rt1.scheduling import lerobot_command

    _, checkpoint, _ = robot_checkpoint
    args = ["--strategy.type=base", "--duration=2", *rollout_args(checkpoint, tmp_path / "a.jsonl", *robot)]
    with pytest.raises(subprocess.CalledProcessError) as error:
        lerobot_command("lerobot-rollout", *args, *([f"--task={task}"] if task else []), timeout=300)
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
        "lerobot-rollout", "--strategy.type=episodic", "--dataset.repo_id=local/rollout_rt1",
        f"--dataset.root={tmp_path / 'rollout'}", f"--dataset.single_task={TASKS[1]}", "--dataset.num_episodes=1",
        "--dataset.episode_time_s=2", "--dataset.reset_time_s=0", "--dataset.push_to_hub=false",
        *rollout_args(checkpoint, tmp_path / "actions.jsonl"),
    )
    sent = read_actions(tmp_path / "actions.jsonl")
    dataset = LeRobotDataset("local/rollout_rt1", root=tmp_path / "rollout", video_backend="pyav")
    assert dataset.meta.total_episodes == 1 and dataset.num_frames == len(sent) >= 3  # 2 s on a busy host
    frames = [dataset[i] for i in range(dataset.num_frames)]
    recorded = np.stack([f["action"].numpy() for f in frames])
    np.testing.assert_allclose(recorded, sent, atol=1e-4)  # the policy's actions, as the robot was sent them
    state = np.stack([f["observation.state"].numpy() for f in frames])
    np.testing.assert_allclose(state[1:], sent[:-1], atol=1e-4)  # and the arm followed them
    assert {f["task"] for f in frames} == {TASKS[1]}
    assert frames[0]["observation.images.front"].shape == frames[0]["observation.images.wrist"].shape == (3, 480, 640)
    low, high = action_range(root)
    assert ((recorded >= low - 1e-3) & (recorded <= high + 1e-3)).all()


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


def _start(cmd: list[str], log: Path):
    import os
    import subprocess
    import sys

    from lerobot_rt1 import scheduling

    env = {**os.environ, **scheduling.CPU_TRAINING_ENV, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    return scheduling.popen([sys.executable, *cmd], stdout=open(log, "w"), stderr=subprocess.STDOUT, env=env)


def _stop(*procs) -> None:
    for proc in procs:
        proc.kill()
        proc.wait()


def test_async_inference_serves_rt1_to_a_robot_client(robot_checkpoint, tmp_path):
    """LeRobot's policy server (through lerobot_rt1.policy_server) and robot client on the loopback
    address: the 30 fps / history_stride=10 checkpoint served at 3 Hz, one action per observation."""
    _, checkpoint, _ = robot_checkpoint
    port = _free_port()
    server_log, client_log, actions = tmp_path / "server.log", tmp_path / "client.log", tmp_path / "actions.jsonl"
    server = _start(["-m", "lerobot_rt1.policy_server", "--host=127.0.0.1", f"--port={port}", "--fps=3"], server_log)
    client = None
    try:
        assert _wait_for(server_log, "RT-1 policy server started", 120), server_log.read_text()[-3000:]
        client = _start(["-m", "lerobot.async_inference.robot_client", "--robot.type=rt1_sim_so100",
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
    assert np.isfinite(sent).all()


def test_policy_server_sets_the_history_for_its_fps_and_refuses_one_that_breaks_it(robot_checkpoint):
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
