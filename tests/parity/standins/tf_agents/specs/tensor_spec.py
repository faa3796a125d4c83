"""Stand-in for tf_agents.specs.tensor_spec: TensorFlow's own spec classes."""

from tensorflow.python.framework.tensor_spec import BoundedTensorSpec, TensorSpec  # noqa: F401
