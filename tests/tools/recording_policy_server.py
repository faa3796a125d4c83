"""``python -m lerobot_rt1.policy_server`` that also writes every action it sends to a robot client.

    RT1_SERVED_LOG=served.jsonl python tests/tools/recording_policy_server.py --host=127.0.0.1 --port=... --fps=3

One JSON line per action: the observation's timestep it answers, the action's own timestep and its values,
so a test can check that the robot performed exactly what the policy chose.
"""

import json
import os

from lerobot_rt1 import policy_server

rt1_server_class = policy_server._server_class


def recording_server_class():
    class RecordingServer(rt1_server_class()):
        def _predict_action_chunk(self, observation_t):
            chunk = super()._predict_action_chunk(observation_t)
            with open(os.environ["RT1_SERVED_LOG"], "a") as f:
                for action in chunk:
                    f.write(json.dumps({"observation": observation_t.get_timestep(), "timestep": action.get_timestep(),
                                        "action": action.get_action().tolist()}) + "\n")
            return chunk

    return RecordingServer


policy_server._server_class = recording_server_class  # (this tool's process only)
policy_server.main()
