"""Stand-in for tf_agents.utils.nest_utils.get_outer_rank: how many leading (batch, time) axes a nest has
beyond its spec's shapes."""

import tensorflow as tf


def get_outer_rank(tensors, specs):
    tensor = tf.nest.flatten(tensors)[0]
    spec = tf.nest.flatten(specs)[0]
    return len(tensor.shape) - len(spec.shape)
