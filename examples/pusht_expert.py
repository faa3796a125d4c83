"""A scripted PushT controller: get behind the T-block, then push it towards the goal.

It ignores the block's rotation, so it moves the block onto the target area without aligning it;
good enough to make demonstrations that an imitation policy can learn from.
"""

from __future__ import annotations

import numpy as np


class PushTExpert:
    """``act(env) -> (2,)`` target agent position in pixels, read from the env's physics state."""

    def __init__(self, standoff: float = 65.0, push: float = 60.0, detour: float = 110.0):
        self.standoff, self.push, self.detour = standoff, push, detour

    def act(self, env) -> np.ndarray:
        sim = env.unwrapped
        agent = np.asarray(sim.agent.position, dtype=np.float64)
        block = np.asarray(sim.block.position, dtype=np.float64)
        goal = np.asarray(sim.goal_pose[:2], dtype=np.float64)
        to_goal = goal - block
        distance = np.linalg.norm(to_goal)
        if distance < 8:
            return agent.astype(np.float32)
        direction = to_goal / distance
        side = np.array([-direction[1], direction[0]])
        along, lateral = np.dot(agent - block, direction), np.dot(agent - block, side)
        if along < -20 and abs(lateral) < 20:
            target = agent + direction * self.push  # behind the block and lined up: push
        elif along < -20:
            target = block - direction * self.standoff  # behind but off to the side: line up
        else:
            # In front of or beside the block: go around it rather than through it.
            sign = np.sign(lateral) or 1.0
            target = block + side * sign * self.detour - direction * self.standoff
        return np.clip(target, 0, 512).astype(np.float32)
