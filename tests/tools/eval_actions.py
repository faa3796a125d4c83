"""`lerobot-eval`, also writing every action it sent to the envs: `actions.npy` (steps, n_envs, action_dim)
in $RT1_EVAL_LOG, with the observation each answered (`states.npy`, the envs' `agent_pos` or state).

The envs' vector step is wrapped to record; everything else is LeRobot's own `lerobot-eval`.
"""

import os
from pathlib import Path

import gymnasium as gym
import numpy as np
from lerobot.scripts import lerobot_eval

_actions: list[np.ndarray] = []
_states: list[np.ndarray] = []


def _state(observation) -> np.ndarray:
    for key in ("agent_pos", "state"):
        if isinstance(observation, dict) and key in observation:
            return np.asarray(observation[key], dtype=np.float64)
    return np.zeros(0)


def _record(cls):
    step, reset = cls.step, cls.reset
    last: dict[int, np.ndarray] = {}

    def recorded_reset(self, *args, **kwargs):
        observation, info = reset(self, *args, **kwargs)
        last[id(self)] = _state(observation)
        return observation, info

    def recorded_step(self, actions):
        _actions.append(np.array(actions, dtype=np.float64))
        _states.append(last.get(id(self), np.zeros(0)))
        out = step(self, actions)
        last[id(self)] = _state(out[0])
        out_dir = Path(os.environ["RT1_EVAL_LOG"])
        np.save(out_dir / "actions.npy", np.stack(_actions))
        np.save(out_dir / "states.npy", np.stack(_states))
        return out

    cls.step, cls.reset = recorded_step, recorded_reset


if __name__ == "__main__":
    _record(gym.vector.SyncVectorEnv)
    lerobot_eval.main()
