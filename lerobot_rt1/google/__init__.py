"""Google's RT-1 checkpoints (google-research/robotics_transformer) as LeRobot RT-1 policies.

    python -m lerobot_rt1.google.convert SOURCE OUTPUT_DIR      # or: lerobot-rt1-convert-tf

- ``convert``: the official configuration, the converted policy folder and its command line;
- ``checkpoint``: a ``tf.train.Checkpoint`` bundle (or a SavedModel's variables) read without TensorFlow;
- ``weights``: which official tensor fills which parameter of ``RT1``, and how it is laid out;
- ``policy_specs``: the action spec of a tf_agents ``policy_specs.pbtxt``.
"""
