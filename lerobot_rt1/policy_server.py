"""RT-1 behind LeRobot's async inference: its gRPC policy server, accepting ``rt1``.

LeRobot's ``lerobot.async_inference.policy_server`` serves only its own policy types and loads no
plugins. This entry point loads the installed LeRobot plugins and starts the same server, serving ``rt1``
too (LeRobot's list of served types is left as it is), with one addition for RT-1: when a robot client
sends its policy, the policy's history is set for the server's ``--fps`` (``RT1Policy.set_control_rate``),
so its frames lie as far apart in seconds as in training; a rate that cannot do that is refused before
the first observation.

    python -m lerobot_rt1.policy_server --host=127.0.0.1 --port=8080 --fps=3
    python -m lerobot.async_inference.robot_client --policy_type=rt1 --pretrained_name_or_path=<checkpoint> \\
        --robot.type=so100_follower ... --task="pick up the cube" --fps=3 --actions_per_chunk=1

Each observation the server acts on is one history frame: run the client and server at the rate the
history was trained at (30 fps data with ``history_stride=10``: 3 Hz, RT-1's own), or at a multiple of
it the machine can hold. RT-1 predicts one action per observation: ``--actions_per_chunk=1``; the server
numbers it as the action after the one the observation follows, so the client performs every one.
"""

import dataclasses
import inspect
import logging
import pickle  # nosec: LeRobot's async-inference protocol pickles its RemotePolicyConfig
from concurrent import futures
from dataclasses import asdict
from pprint import pformat

import draccus

logger = logging.getLogger(__name__)

# What this server takes from LeRobot's, checked when it starts.
_SPEC_FIELDS = {"policy_type", "pretrained_name_or_path", "device", "lerobot_features", "actions_per_chunk",
                "rename_map"}


def _check_lerobot(policy_server) -> None:
    """Fail in one line, naming LeRobot's version, if its policy server no longer has the names RT-1's builds
    on: ``RemotePolicyConfig``'s fields, ``PolicyServer._time_action_chunk(t_0, action_chunk, i_0)`` (called
    by ``_predict_action_chunk``) and ``TimedAction(timestamp, timestep, action)``."""
    import lerobot

    server = policy_server.PolicyServer
    specs = getattr(policy_server, "RemotePolicyConfig", None)
    time_chunk = getattr(server, "_time_action_chunk", None)
    predict = getattr(server, "_predict_action_chunk", None)
    found = {
        "RemotePolicyConfig with " + ", ".join(sorted(_SPEC_FIELDS)): dataclasses.is_dataclass(specs)
        and _SPEC_FIELDS <= {f.name for f in dataclasses.fields(specs)},
        "PolicyServer._time_action_chunk(t_0, action_chunk, i_0)": callable(time_chunk)
        and list(inspect.signature(time_chunk).parameters)[1:] == ["t_0", "action_chunk", "i_0"],
        "PolicyServer._predict_action_chunk calling it": "_time_action_chunk" in getattr(
            getattr(predict, "__code__", None), "co_names", ()),
        "TimedAction(timestamp, timestep, action)": hasattr(policy_server, "TimedAction")
        and {"timestamp", "timestep", "action"} <= set(inspect.signature(policy_server.TimedAction).parameters),
    }
    missing = [name for name, ok in found.items() if not ok]
    if missing:
        raise RuntimeError(f"lerobot_rt1.policy_server needs LeRobot 0.6's policy server, but lerobot "
                           f"{lerobot.__version__} has no {'; no '.join(missing)}.")


def _server_class():
    """LeRobot's ``PolicyServer``, also serving ``rt1`` (LeRobot's own list of served types is left as it is).

    Two places lack a hook (upstream, a policy server that serves any registered policy type and a setting to
    number a one-action chunk after the observed step would remove this class): an RT-1 the robot client asks
    for is loaded here as LeRobot's server loads its own types (``from_pretrained``, then the checkpoint's
    processors with the client's device and rename map), its history then set for the server's fps; and
    ``_time_action_chunk`` numbers RT-1's action one step later (see ``RT1PolicyServer``).
    """
    from lerobot.async_inference import policy_server
    from lerobot.policies import make_pre_post_processors
    from lerobot.transport import services_pb2

    from lerobot_rt1.modeling_rt1 import RT1Policy

    _check_lerobot(policy_server)

    class RT1PolicyServer(policy_server.PolicyServer):
        """LeRobot's policy server, also serving ``rt1``; an RT-1 it loads gets its history set for the
        server's fps."""

        def SendPolicyInstructions(self, request, context):  # noqa: N802 (gRPC's name)
            specs = pickle.loads(request.data)  # nosec (as LeRobot's server reads it)
            if not isinstance(specs, policy_server.RemotePolicyConfig) or specs.policy_type != RT1Policy.name:
                return super().SendPolicyInstructions(request, context)
            if not self.running:
                self.logger.warning("Server is not running. Ignoring policy instructions.")
                return services_pb2.Empty()
            self.logger.info("Receiving policy instructions from %s | RT-1 from %s | device %s", context.peer(),
                             specs.pretrained_name_or_path, specs.device)
            self.device, self.policy_type = specs.device, specs.policy_type
            self.lerobot_features, self.actions_per_chunk = specs.lerobot_features, specs.actions_per_chunk
            self.policy = RT1Policy.from_pretrained(specs.pretrained_name_or_path).to(self.device)
            device = {"device": self.device}
            self.preprocessor, self.postprocessor = make_pre_post_processors(
                self.policy.config, pretrained_path=specs.pretrained_name_or_path,
                preprocessor_overrides={"device_processor": device,
                                        "rename_observations_processor": {"rename_map": specs.rename_map}},
                postprocessor_overrides={"device_processor": device})
            stride = self.policy.set_control_rate(self.config.fps)
            self.policy.reset()
            self.logger.info("RT-1 at %s Hz: a history frame every %d observation(s)", self.config.fps, stride)
            return services_pb2.Empty()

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

    logger.info(pformat(asdict(cfg)))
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
