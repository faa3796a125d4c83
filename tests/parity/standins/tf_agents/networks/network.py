"""Stand-in for tf_agents.networks.network.Network: a Keras layer called as ``net(observations,
network_state=..., training=...)`` that keeps its input spec and exposes ``state_spec``."""

import tensorflow as tf


class Network(tf.keras.layers.Layer):
    def __init__(self, input_tensor_spec=None, state_spec=(), name=None, **kwargs):
        super().__init__(name=name, **kwargs)
        self._input_tensor_spec = input_tensor_spec
        if not hasattr(self, "_state_spec"):
            self._state_spec = state_spec

    @property
    def state_spec(self):
        return self._state_spec

    @property
    def input_tensor_spec(self):
        return self._input_tensor_spec
