"""RT-1 behind LeRobot's async inference: its gRPC policy server, accepting ``rt1``.

LeRobot's ``lerobot.async_inference.policy_server`` serves only its own policy types and loads no
plugins. This entry point loads the installed LeRobot plugins, adds ``rt1`` to the served types and starts
the same server, with one addition for RT-1: when a robot client sends its policy, the policy's history
is set for the server's ``--fps`` (``RT1Policy.set_control_rate``), so its frames lie as far apart in
seconds as in training; a rate that cannot do that is refused before the first observation.

    python -m lerobot_rt1.policy_server --host=127.0.0.1 --port=8080 --fps=3
    python -m lerobot.async_inference.robot_client --policy_type=rt1 --pretrained_name_or_path=<checkpoint> \\
        --robot.type=so100_follower ... --task="pick up the cube" --fps=3 --actions_per_chunk=1

Each observation the server acts on is one history frame: run the client and server at the rate the
history was trained at (30 fps data with ``history_stride=10``: 3 Hz, RT-1's own), or at a multiple of
it the machine can hold. RT-1 predicts one action per observation: ``--actions_per_chunk=1``; the server
numbers it as the action after the one the observation follows, so the client performs every one.
"""

from __future__ import annotations

import logging
from concurrent import futures
from dataclasses import asdict
from pprint import pformat

import draccus


def _server_class():
    from lerobot.async_inference import constants, policy_server

    from lerobot_rt1.modeling_rt1 import RT1Policy

    if "rt1" not in constants.SUPPORTED_POLICIES:  # the list the server checks (one object, shared)
        constants.SUPPORTED_POLICIES.append("rt1")

    class RT1PolicyServer(policy_server.PolicyServer):
        """LeRobot's policy server; an RT-1 it loads gets its history set for the server's fps."""

        def SendPolicyInstructions(self, request, context):  # noqa: N802 (gRPC's name)
            reply = super().SendPolicyInstructions(request, context)
            if isinstance(getattr(self, "policy", None), RT1Policy):
                stride = self.policy.set_control_rate(self.config.fps)
                self.policy.reset()
                self.logger.info("RT-1 at %s Hz: a history frame every %d observation(s)", self.config.fps, stride)
            return reply

        def _time_action_chunk(self, t_0, action_chunk, i_0):
            """RT-1's action answers the observation taken after action ``i_0``: it is action ``i_0 + 1``
            (LeRobot's client drops a chunk's actions numbered up to the last one it performed, which for
            a chunk policy is the step its observation already shows)."""
            if not isinstance(getattr(self, "policy", None), RT1Policy):
                return super()._time_action_chunk(t_0, action_chunk, i_0)
            dt = self.config.environment_dt
            return [policy_server.TimedAction(timestamp=t_0 + (i + 1) * dt, timestep=i_0 + 1 + i, action=action)
                    for i, action in enumerate(action_chunk)]

    return RT1PolicyServer


def serve(cfg) -> None:
    """Start the server for ``cfg`` (LeRobot's ``PolicyServerConfig``) and block until it ends."""
    import grpc
    from lerobot.transport import services_pb2_grpc

    logging.info(pformat(asdict(cfg)))
    server_impl = _server_class()(cfg)
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
    services_pb2_grpc.add_AsyncInferenceServicer_to_server(server_impl, server)
    server.add_insecure_port(f"{cfg.host}:{cfg.port}")
    server_impl.logger.info(f"RT-1 policy server started on {cfg.host}:{cfg.port}")
    server.start()
    server.wait_for_termination()


def main() -> None:
    from lerobot.async_inference.configs import PolicyServerConfig
    from lerobot.utils.import_utils import register_third_party_plugins
    from lerobot.utils.utils import init_logging

    init_logging()
    register_third_party_plugins()
    serve(draccus.parse(PolicyServerConfig))


if __name__ == "__main__":
    main()
