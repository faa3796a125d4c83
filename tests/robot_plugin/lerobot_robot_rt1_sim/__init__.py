"""A simulated SO-100-shaped arm, a LeRobot third-party robot plugin (``--robot.type=rt1_sim_so100``).

Six joint positions (``shoulder_pan.pos`` ... ``gripper.pos``, in degrees as LeRobot's SO-100 follower
reports them, gripper 0-100) and two 640x480 RGB cameras, ``front`` and ``wrist``, whose pictures move
with the joints: the front camera shows a square whose place follows the first two joints and whose
size follows the elbow; the wrist camera's colour follows the wrist joints and gripper. A commanded
position is reached at once (clipped to the joint's range). ``joint_names`` / ``camera_names`` change
the shape to check what a checkpoint says of another robot. ``action_log`` names a file that gets one
JSON line per action sent (what a test reads back).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from lerobot.robots import Robot, RobotConfig

SO100_JOINTS = ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper"]
RANGE = {name: (-100.0, 100.0) for name in SO100_JOINTS} | {"gripper": (0.0, 100.0)}


@RobotConfig.register_subclass("rt1_sim_so100")
@dataclass(kw_only=True)
class SimSO100Config(RobotConfig):
    joint_names: list[str] = field(default_factory=lambda: list(SO100_JOINTS))
    camera_names: list[str] = field(default_factory=lambda: ["front", "wrist"])
    width: int = 640
    height: int = 480
    seed: int = 0
    action_log: str | None = None


class SimSO100(Robot):
    config_class = SimSO100Config
    name = "rt1_sim_so100"

    def __init__(self, config: SimSO100Config):
        super().__init__(config)
        self.config = config
        rng = np.random.default_rng(config.seed)
        self.joints = {n: float(rng.uniform(*RANGE.get(n, (-100.0, 100.0))) * 0.5) for n in config.joint_names}
        self._connected = False
        self.steps = 0

    @property
    def _joint_features(self) -> dict[str, type]:
        return {f"{n}.pos": float for n in self.config.joint_names}

    @cached_property
    def observation_features(self) -> dict:
        cameras = {c: (self.config.height, self.config.width, 3) for c in self.config.camera_names}
        return {**self._joint_features, **cameras}

    @cached_property
    def action_features(self) -> dict:
        return self._joint_features

    @property
    def is_connected(self) -> bool:
        return self._connected

    def connect(self, calibrate: bool = True) -> None:
        self._connected = True

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass

    def _unit(self, index: int) -> float:
        """Joint ``index`` (wrapping) scaled to [0, 1] over its range."""
        name = self.config.joint_names[index % len(self.config.joint_names)]
        low, high = RANGE.get(name, (-100.0, 100.0))
        return (self.joints[name] - low) / (high - low)

    def _frame(self, camera: str) -> np.ndarray:
        h, w = self.config.height, self.config.width
        frame = np.full((h, w, 3), 40, dtype=np.uint8)
        if camera == self.config.camera_names[0]:
            size = int(40 + 120 * self._unit(2))
            y, x = int(self._unit(1) * (h - size)), int(self._unit(0) * (w - size))
            frame[y : y + size, x : x + size] = (230, 180, 40)
        else:
            frame[:] = (int(255 * self._unit(3)), int(255 * self._unit(4)), int(255 * self._unit(5)))
        return frame

    def get_observation(self) -> dict:
        if not self._connected:
            raise ConnectionError(f"{self} is not connected.")
        observation = {f"{n}.pos": self.joints[n] for n in self.config.joint_names}
        return observation | {c: self._frame(c) for c in self.config.camera_names}

    def send_action(self, action: dict) -> dict:
        if not self._connected:
            raise ConnectionError(f"{self} is not connected.")
        sent = {}
        for name in self.config.joint_names:
            low, high = RANGE.get(name, (-100.0, 100.0))
            self.joints[name] = float(np.clip(action[f"{name}.pos"], low, high))
            sent[f"{name}.pos"] = self.joints[name]
        self.steps += 1
        if self.config.action_log:
            with open(self.config.action_log, "a") as f:
                f.write(json.dumps({"time": time.time(), "action": sent}) + "\n")
        return sent

    def disconnect(self) -> None:
        self._connected = False


__all__ = ["SimSO100", "SimSO100Config"]
