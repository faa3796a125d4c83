"""Run Google's official RT-1 network (google-research/robotics_transformer) on seeded random weights and
record what it does: the reference the converted PyTorch policy is tested against.

Outside the project's environment, with TensorFlow and a checkout of the official code::

    python -m venv /tmp/tfenv
    /tmp/tfenv/bin/pip install "tensorflow-cpu==2.18.*" "tf-keras==2.18.*" gin-config
    git clone https://github.com/google-research/robotics_transformer /tmp/rt_official/robotics_transformer
    TF_USE_LEGACY_KERAS=1 /tmp/tfenv/bin/python tests/parity/run_official.py --official /tmp/rt_official \\
        --checkpoint /tmp/rt1_parity/ckpt

The official modules run unmodified. What they import from tensor2robot and tf_agents (neither installs
on TensorFlow 2.18) comes from ``tests/parity/standins/``: an ordered mapping for ``TensorSpecStruct``,
TensorFlow's own spec classes, ``get_outer_rank`` and a Keras-layer ``Network``. The image encoder is
built without ImageNet weights (the official default loads an ``.h5`` file the repository keeps in Git
LFS): its weights are the seeded random ones below.

Writes ``--checkpoint`` (a ``tf.train.Checkpoint`` with the released checkpoints' key layout,
``agent/_actor_network/...``) and ``--out`` (JSON: the official network's tokens, logits and actions for
each of ``--steps`` closed-loop calls from its initial state, with the frames and instruction vector
regenerated from ``--seed``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
# the official code's action spec (the released policy_specs.pbtxt), flattened in this order
ACTION_SPEC = {"world_vector": (3, -1.0, 1.0), "rotation_delta": (3, -1.5707963, 1.5707963),
               "gripper_closedness_action": (1, -1.0, 1.0), "base_displacement_vertical_rotation": (1, -3.1415927,
                                                                                                   3.1415927),
               "base_displacement_vector": (2, -1.0, 1.0), "terminate_episode": (3, 0, 1)}
# the token order of the RT-1 tokenizer in google-deepmind/open_x_embodiment (models/rt1.py)
ACTION_ORDER = ["terminate_episode", "world_vector", "rotation_delta", "gripper_closedness_action",
                "base_displacement_vertical_rotation", "base_displacement_vector"]


def inputs(seed: int, steps: int):
    """(frames (steps, 256, 320, 3) uint8, instruction (512,) float32): a moving bright square on noise, so
    that every frame differs."""
    import numpy as np

    rng = np.random.default_rng(seed)
    background = rng.integers(0, 256, (256, 320, 3), dtype=np.uint8)
    frames = []
    for t in range(steps):
        frame = background.copy()
        y, x = 30 + 17 * t % 180, 40 + 23 * t % 240
        frame[y : y + 48, x : x + 48] = rng.integers(200, 256, 3, dtype=np.uint8)
        frames.append(frame)
    instruction = rng.standard_normal(512).astype(np.float32)
    return np.stack(frames), instruction / np.linalg.norm(instruction)


def build(official: Path):
    sys.path[:0] = [str(HERE / "standins"), str(official)]
    import gin
    import tensorflow as tf
    from robotics_transformer import transformer_network
    from tensor2robot.utils.tensorspec_utils import TensorSpecStruct
    from tensorflow.python.framework.tensor_spec import BoundedTensorSpec

    # the encoder is gin-configurable: no ImageNet .h5 (random weights are set below)
    gin.bind_parameter("EfficientNetEncoder.weights", None)
    observation_spec = TensorSpecStruct()
    observation_spec["image"] = tf.TensorSpec((256, 320, 3), tf.uint8, name="image")
    observation_spec["natural_language_embedding"] = tf.TensorSpec((512,), tf.float32,
                                                                   name="natural_language_embedding")
    action_spec = TensorSpecStruct()
    for name, (size, low, high) in ACTION_SPEC.items():
        dtype = tf.int32 if name == "terminate_episode" else tf.float32
        action_spec[name] = BoundedTensorSpec((size,), dtype, low, high, name=name)
    net = transformer_network.TransformerNetwork(
        input_tensor_spec=observation_spec, output_tensor_spec=action_spec, vocab_size=256,
        token_embedding_size=512, num_layers=8, layer_size=128, num_heads=8, feed_forward_size=512,
        dropout_rate=0.1, time_sequence_length=6, crop_size=236, action_order=ACTION_ORDER, use_token_learner=True)
    return tf, net


def initial_state(tf, net, batch: int = 1) -> dict:
    return {name: tf.zeros((batch, *spec.shape), spec.dtype) for name, spec in net.state_spec.items()}


def variables_by_key(tf, root) -> dict:
    """Every variable under ``root`` by its checkpoint key (the object path, as ``tf.train.Checkpoint``
    writes it, without ``/.ATTRIBUTES/VARIABLE_VALUE``); a variable reached by several paths is listed
    under each."""
    view, found = tf.train.TrackableView(root), {}

    def walk(obj, path: str) -> None:
        for name, child in view.children(obj).items():
            key = f"{path}/{name}" if path else name
            if isinstance(child, tf.Variable):
                found[key] = child
            else:
                walk(child, key)

    walk(root, "")
    return found


def calibrate_batch_norms(tf, net, frames, instruction) -> dict:
    """Each image-encoder batch norm's moving mean and variance set, in network order, to the statistics
    of its input on ``frames`` (what a trained network's would be near): returns them by layer name."""
    from robotics_transformer.film_efficientnet import preprocessors

    encoder = net._image_tokenizer._tokenizer
    images = preprocessors.convert_dtype_and_crop_images(tf.constant(frames), crop_size=236, training=False,
                                                         pad_then_crop=True, convert_dtype=True)
    images = encoder._prepare_image(images)
    context = tf.tile(tf.constant(instruction[None]), [len(frames), 1])
    inner, stats = encoder.net, {}
    for layer in inner.layers:
        if isinstance(layer, tf.keras.layers.BatchNormalization):
            x = tf.keras.Model(inner.inputs, layer.input)((images, context), training=False)
            mean, variance = tf.nn.moments(x, axes=[0, 1, 2])
            layer.moving_mean.assign(mean)
            layer.moving_variance.assign(variance)
            stats[layer.name] = (mean.numpy(), variance.numpy())
    return stats


def save_policy_like(tf, net, folder: Path) -> None:
    """The network as a SavedModel laid out as tf_agents' ``PolicySaver`` writes a policy (the released
    ``rt_1_tf_trained_for_*`` folders): its variables as ``model_variables/N``, a ``train_step``, the policy's
    dependencies under ``_all_assets`` (TrackableReference pairs, the actor network among them), an
    ``action`` function, and ``policy_specs.pbtxt`` beside it (the specs' ``StructuredValue`` as text)."""
    import collections

    from google.protobuf import text_format
    from tensorflow.python.saved_model import nested_structure_coder

    reference = collections.namedtuple("TrackableReference", ["name", "ref"])
    saved = tf.Module()
    saved.model_variables = list(net.variables)
    saved.train_step = tf.Variable(0, dtype=tf.int64)
    saved._all_assets = [reference("_actor_network", net)]
    observation_spec = {name: tf.TensorSpec((1, *spec.shape), spec.dtype)
                        for name, spec in net._input_tensor_spec.items()}

    @tf.function(input_signature=[observation_spec])
    def action(observation):
        actions, _ = net(observation, network_state=initial_state(tf, net), training=False)
        return actions

    saved.action = action
    tf.saved_model.save(saved, str(folder))
    trajectory = collections.namedtuple("Trajectory", ["observation", "action"])
    observations, actions = dict(net._input_tensor_spec.items()), dict(net._output_tensor_spec.items())
    specs = {"collect_data_spec": trajectory(observations, actions),
             "policy_state_spec": dict(net.state_spec.items())}
    proto = nested_structure_coder.encode_structure(specs)
    (folder / "policy_specs.pbtxt").write_text(text_format.MessageToString(proto))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--official", type=Path, required=True, help="folder holding robotics_transformer/")
    parser.add_argument("--checkpoint", type=Path, required=True, help="prefix of the tf.train.Checkpoint to write")
    parser.add_argument("--out", type=Path, default=HERE / "official_rollout.json")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=12)
    parser.add_argument("--saved-model", type=Path, help="also write the network as a tf_agents-style SavedModel here")
    args = parser.parse_args()
    if os.environ.get("TF_USE_LEGACY_KERAS") != "1":
        parser.exit(2, f"{parser.prog}: error: set TF_USE_LEGACY_KERAS=1 (the official code is Keras 2)\n")
    import numpy as np

    sys.path.insert(0, str(HERE))
    from weights import needs_statistics, random_weights

    tf, net = build(args.official)
    frames, instruction = inputs(args.seed, args.steps)
    observation = {"image": tf.constant(frames[:1]), "natural_language_embedding": tf.constant(instruction[None])}
    net(observation, network_state=initial_state(tf, net), training=False)  # builds the variables
    root = tf.train.Checkpoint(agent=tf.Module())
    root.agent._actor_network = net
    # the keys a checkpoint writes (one path per variable), as in the released checkpoints
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        keys = {name.removesuffix("/.ATTRIBUTES/VARIABLE_VALUE")
                for name, _ in tf.train.list_variables(root.write(f"{tmp}/layout"))}
    by_key = {k: v for k, v in variables_by_key(tf, root).items()
              if k in keys and k.startswith("agent/_actor_network/")}
    shapes = {k: tuple(v.shape) for k, v in by_key.items()}
    for key, value in random_weights(shapes, args.seed).items():
        by_key[key].assign(value.astype(by_key[key].dtype.as_numpy_dtype))
    # Keras' Normalization layer copies its mean and variance into constants when it is built, and again
    # when weights are loaded through Keras (as the official default loads ImageNet's .h5); an object-based
    # checkpoint restore does not. Do what Keras' loading does, so the checkpoint's values are the ones used.
    for layer in net._image_tokenizer._tokenizer.net.layers:
        layer.finalize_state()
    calibrate_batch_norms(tf, net, frames, instruction)
    statistics = {k: v.numpy() for k, v in by_key.items() if needs_statistics(k)}
    path = root.write(str(args.checkpoint))
    written = tf.train.list_variables(path)
    print(f"wrote {path}: {len(written)} tensors; {len(statistics)} batch-norm statistics measured")
    if args.saved_model:
        save_policy_like(tf, net, args.saved_model)
        print(f"wrote the SavedModel {args.saved_model}")

    state, steps = initial_state(tf, net), []
    for t in range(args.steps):
        observation = {"image": tf.constant(frames[t : t + 1]),
                       "natural_language_embedding": tf.constant(instruction[None])}
        actions, state = net(observation, network_state=state, training=False)
        logits = net.get_aux_info()["action_predictions_logits"][0].numpy()  # (11, 256), ACTION_ORDER's tokens
        steps.append({"tokens": logits.argmax(-1).tolist(),
                      "actions": {k: np.asarray(v[0]).tolist() for k, v in actions.items()}, "logits": logits})
    np.savez_compressed(args.out.with_suffix(".npz"), logits=np.stack([s.pop("logits") for s in steps]),
                        **{f"statistics/{k}": v for k, v in statistics.items()})
    args.out.write_text(json.dumps({"seed": args.seed, "steps": args.steps, "action_order": ACTION_ORDER,
                                    "action_spec": ACTION_SPEC, "rollout": steps}, indent=1) + "\n")
    print(f"wrote {args.out} and {args.out.with_suffix('.npz')}: tokens per step",
          [s["tokens"] for s in steps])


if __name__ == "__main__":
    main()
