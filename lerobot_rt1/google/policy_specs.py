"""The action spec of a tf_agents ``policy_specs.pbtxt`` without TensorFlow.

tf_agents' ``PolicySaver`` writes the policy's specs beside a SavedModel as the text format of a
``StructuredValue``: ``collect_data_spec`` (a ``Trajectory`` named tuple) holds ``action``, a dict of
``bounded_tensor_spec_value`` entries, each with its shape and its minimum and maximum as tensors. The
released RT-1 checkpoints carry one (``trained_checkpoints/*/policy_specs.pbtxt``).
"""

import re
from pathlib import Path

import numpy as np


def _parse_text_proto(text: str) -> list[tuple[str, object]]:
    """A protobuf text-format message as nested ``[(field, value)]`` lists (scalars as their text)."""
    tokens = re.findall(r'"(?:[^"\\]|\\.)*"|[{}:]|[^\s{}:"]+', text)
    stack: list[list] = [[]]
    i = 0
    while i < len(tokens):
        token = tokens[i]
        if token == "}":
            if len(stack) == 1:
                raise ValueError("unbalanced '}'")
            stack.pop()
            i += 1
        elif i + 1 < len(tokens) and tokens[i + 1] == "{":
            message: list = []
            stack[-1].append((token, message))
            stack.append(message)
            i += 2
        elif i + 2 < len(tokens) and tokens[i + 1] == ":" and tokens[i + 2] == "{":
            message = []
            stack[-1].append((token, message))
            stack.append(message)
            i += 3
        elif i + 2 < len(tokens) and tokens[i + 1] == ":":
            stack[-1].append((token, tokens[i + 2].strip('"')))
            i += 3
        else:
            raise ValueError(f"unexpected {token!r}")
    if len(stack) != 1:
        raise ValueError("unbalanced '{'")
    return stack[0]


def _get(message: list, field: str) -> list:
    return [value for name, value in message if name == field]


def spec_bounds(pbtxt: str | Path) -> dict[str, tuple[int, float, float]]:
    """The action spec of a tf_agents ``policy_specs.pbtxt`` (beside the released checkpoints):
    ``{name: (size, low, high)}`` of each bounded spec in ``collect_data_spec.action``; a bound given per
    element (not one number) is an error naming the spec."""
    try:
        root = _parse_text_proto(Path(pbtxt).read_text())
        fields = {f["key"]: f["value"] for f in (dict(x) for x in _get(_get(root, "dict_value")[0], "fields"))}
        trajectory = _get(fields["collect_data_spec"], "named_tuple_value")[0]
        values = {v["key"]: v["value"] for v in (dict(x) for x in _get(trajectory, "values"))}
        actions = _get(values["action"], "dict_value")[0]
    except (OSError, ValueError, KeyError, IndexError) as e:
        raise ValueError(f"{pbtxt}: no action spec readable in it ({type(e).__name__}: {e})") from None
    spec = {}
    for entry in (dict(x) for x in _get(actions, "fields")):
        bounded = _get(entry["value"], "bounded_tensor_spec_value")
        if not bounded:
            raise ValueError(f"{pbtxt}: action {entry['key']!r} is not a bounded spec")
        bounded = bounded[0]
        size = int(np.prod([int(dict(d)["size"]) for d in _get(_get(bounded, "shape")[0], "dim")]))
        bounds = []
        for side in ("minimum", "maximum"):
            tensor = _get(bounded, side)[0]
            numbers = _get(tensor, "float_val") + _get(tensor, "int_val") + _get(tensor, "double_val")
            if len(numbers) != 1 or _get(tensor, "tensor_content"):
                raise ValueError(f"{pbtxt}: action {entry['key']!r} has a {side} per element; only one number "
                                 "for all its dims is read")
            bounds.append(float(numbers[0]))
        spec[entry["key"]] = (size, *bounds)
    return spec
