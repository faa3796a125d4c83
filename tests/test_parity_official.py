"""Google's official RT-1 network against its conversion: the weights the TensorFlow harness ran
(``tests/parity/``: rebuilt from the released rt1main layout, the seed and the measured batch-norm statistics)
are written as a ``tf.train.Checkpoint``, converted by ``python -m lerobot_rt1.google.convert``, loaded as any
RT-1 checkpoint is and run closed loop on the harness's frames from a fresh start.

Tokens must be the official ones at every step (a flip only where the official logits of the two tokens are
within 1e-4), logits within 1e-4, and the actions the postprocessor makes the official actions."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from lerobot_rt1.google.convert import ACTION_NAMES, ACTION_SPEC, CAMERA, INSTRUCTION, main
from lerobot_rt1.modeling_rt1 import RT1Policy

PARITY = Path(__file__).parent / "parity"
sys.path[:0] = [str(PARITY), str(Path(__file__).parent / "tools")]
from run_official import inputs  # noqa: E402  (numpy only)
from test_parity_fixture import official_weights  # noqa: E402
from tf_bundle_writer import policy_saver_layout, write_bundle  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


@pytest.fixture(scope="module")
def official():
    rollout = json.loads((PARITY / "official_rollout.json").read_text())
    return rollout, np.load(PARITY / "official_rollout.npz")["logits"]


def _observations(steps: int):
    frames, instruction = inputs(0, steps)  # the harness's frames (256, 320, 3) uint8 and instruction vector
    for frame in frames:
        yield {CAMERA: torch.from_numpy(frame), INSTRUCTION: torch.from_numpy(instruction)}


def _flat_official_action(actions: dict) -> np.ndarray:
    """The official action dict as the converted policy's 11 numbers (terminate: the one-hot's class)."""
    values = []
    for name in ACTION_SPEC:
        value = np.asarray(actions[name], dtype=np.float64)
        values += [float(np.argmax(value))] if name == "terminate_episode" else value.tolist()
    return np.array(values)


def test_converted_checkpoint_acts_as_the_official_network(converted, official):
    from lerobot.policies.factory import make_pre_post_processors

    rollout, official_logits = official
    policy = RT1Policy.from_pretrained(converted).eval()
    preprocessor, postprocessor = make_pre_post_processors(policy.config, pretrained_path=str(converted))
    assert policy.config.action_feature_names == ACTION_NAMES
    order = policy.token_order

    # logits and tokens, one call per step (its own history)
    policy.reset()
    for t, observation in enumerate(_observations(rollout["steps"])):
        logits = policy.step_logits(preprocessor(observation))[0][order].numpy()  # (11, 256) in token order
        expected = official_logits[t]
        np.testing.assert_allclose(logits, expected, atol=1e-4, rtol=0, err_msg=f"step {t}")
        tokens, official_tokens = logits.argmax(-1), np.array(rollout["rollout"][t]["tokens"])
        for k in np.flatnonzero(tokens != official_tokens):  # a flip only between tied official logits
            assert abs(expected[k, tokens[k]] - expected[k, official_tokens[k]]) < 1e-4, (t, k)

    # actions through the LeRobot road: preprocessor -> select_action -> postprocessor
    policy.reset()
    for t, observation in enumerate(_observations(rollout["steps"])):
        action = postprocessor(policy.select_action(preprocessor(observation)))[0].numpy()
        np.testing.assert_allclose(action, _flat_official_action(rollout["rollout"][t]["actions"]), atol=1e-5,
                                   err_msg=f"step {t}")


def test_a_savedmodel_converts_to_the_same_policy(converted, tmp_path):
    """The same weights laid out as a tf_agents PolicySaver SavedModel (variables ``model_variables/N``,
    named through the object graph) convert to the same weights and config."""
    from safetensors.torch import load_file

    weights, _ = official_weights()
    keys, graph = policy_saver_layout(weights)
    folder = tmp_path / "rt_1_tf_trained_for_000000000"
    write_bundle(folder / "variables" / "variables", keys, graph)
    main([str(folder), str(tmp_path / "from_savedmodel")])
    ours, theirs = load_file(tmp_path / "from_savedmodel/model.safetensors"), load_file(converted / "model.safetensors")
    assert ours.keys() == theirs.keys() and all(torch.equal(ours[k], theirs[k]) for k in ours)
    assert (tmp_path / "from_savedmodel/config.json").read_text() == (converted / "config.json").read_text()


def test_a_checkpoint_that_does_not_fit_is_named_in_one_line(tmp_path, capsys):
    weights, _ = official_weights()
    name = "agent/_actor_network/_image_tokenizer/_tokenizer/net/layer_with_weights-1/kernel"  # the stem conv
    weights[name] = np.zeros((3, 3, 3, 48), np.float32)
    write_bundle(tmp_path / "bad" / "ckpt-0", weights)
    with pytest.raises(SystemExit) as exit_:
        main([str(tmp_path / "bad"), str(tmp_path / "out")])
    assert exit_.value.code == 2
    error = capsys.readouterr().err
    assert f"{name} (3, 3, 3, 48)" in error and "(40, 3, 3, 3)" in error and len(error.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()
