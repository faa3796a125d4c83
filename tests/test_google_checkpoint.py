"""Reading tf.train.Checkpoint bundles without TensorFlow (``lerobot_rt1.google.checkpoint``): a bundle that
TensorFlow wrote (values as written), and the real indexes of the released RT-1 checkpoints."""

from pathlib import Path

import numpy as np
import pytest

from lerobot_rt1.google.checkpoint import BundleError, TFCheckpoint, read_index

FIXTURES = Path(__file__).parent / "fixtures"
SMALL = FIXTURES / "tf_bundle/small"
INDEXES = FIXTURES / "rt1_tf_index"
NET = "agent/_actor_network/"


def test_reads_what_tensorflow_wrote():
    expected = dict(np.load(FIXTURES / "tf_bundle/expected.npz"))
    for source in (SMALL, SMALL / "ckpt-1", SMALL / "ckpt-1.index"):
        ckpt = TFCheckpoint(source)
        assert set(ckpt.variables()) == set(expected)
        for name, value in expected.items():
            got = ckpt.read(name)
            assert got.dtype == value.dtype and got.shape == value.shape, name
            np.testing.assert_array_equal(got, value)
    assert ckpt.entries["_CHECKPOINTABLE_OBJECT_GRAPH"].dtype == "string"
    with pytest.raises(BundleError, match="only numeric tensors"):
        ckpt.read("_CHECKPOINTABLE_OBJECT_GRAPH")
    with pytest.raises(KeyError, match="agent/nothing"):
        ckpt.read("agent/nothing")


@pytest.mark.parametrize(("name", "tensors", "values", "width"), [
    ("rt1main", 732, 35_339_431, 512), ("rt1simreal", 732, 35_339_431, 512), ("rt1multirobot", 760, None, 1024)])
def test_real_rt1_indexes(name, tensors, values, width):
    """Snappy-compressed blocks, the real key layout: 235 backbone layers, the transformer, the head."""
    entries = read_index(INDEXES / f"{name}.index")
    net = {k[len(NET):]: e for k, e in entries.items() if k.startswith(NET)}
    assert len(net) == tensors
    if values:
        assert sum(int(np.prod(e.shape)) for e in net.values()) == values
    assert {k: e.dtype for k, e in net.items() if e.dtype != "float32"} == {
        "_image_tokenizer/_tokenizer/net/layer_with_weights-0/count": "int64"}  # Keras' Normalization
    backbone = "_image_tokenizer/_tokenizer/net/layer_with_weights-"
    layers = {int(k[len(backbone):].split("/")[0]) for k in net if k.startswith(backbone)}
    assert layers == set(range(235))
    assert net[backbone + "1/kernel"].shape == (3, 3, 3, 40)  # the stem conv, HWIO
    assert net["_transformer/_position_emb/kernel"].shape == (114, width)
    assert net["_transformer/_output_tokens/kernel"].shape == (width, 256)
    assert net["_image_tokenizer/_tokenizer/conv1x1/kernel"].shape == (1, 1, 1536, 512)


def test_errors_name_the_file(tmp_path):
    not_index = tmp_path / "x.index"
    not_index.write_bytes(b"version https://git-lfs.github.com/spec/v1\n")
    with pytest.raises(BundleError, match=rf"{not_index}: not a TensorFlow checkpoint index"):
        read_index(not_index)
    with pytest.raises(BundleError, match="cannot read the checkpoint index"):
        read_index(tmp_path / "missing.index")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BundleError, match="expected one \\*.index checkpoint file in the folder, found none"):
        TFCheckpoint(tmp_path / "empty")
    # the data shard a Git LFS checkout leaves when the object was not fetched
    (tmp_path / "lfs").mkdir()
    (tmp_path / "lfs/ckpt-1.index").write_bytes((SMALL / "ckpt-1.index").read_bytes())
    (tmp_path / "lfs/ckpt-1.data-00000-of-00001").write_text("version https://git-lfs.github.com/spec/v1\n")
    with pytest.raises(BundleError, match="git lfs pull"):
        TFCheckpoint(tmp_path / "lfs").read(NET + "_table")


def test_reads_a_savedmodel_tensorflow_wrote():
    """A SavedModel laid out as tf_agents' PolicySaver writes one (variables ``model_variables/N``): each
    variable named by its path below the network through the object graph, Keras' aliases skipped."""
    from lerobot_rt1.google.convert import _is_network, _savedmodel_alias, open_official, spec_bounds

    folder = FIXTURES / "tf_savedmodel/small"
    expected = dict(np.load(FIXTURES / "tf_savedmodel/expected.npz"))
    ckpt = TFCheckpoint(folder / "variables/variables")
    assert {k.split("/")[0] for k in ckpt.variables()} == {"model_variables", "train_step"}
    (graph,) = ckpt.read_strings("_CHECKPOINTABLE_OBJECT_GRAPH")
    assert ckpt.entries["_CHECKPOINTABLE_OBJECT_GRAPH"].size == 2 + 4 + len(graph) and len(graph) >= 128  # varint, crc
    paths = ckpt.object_paths(_is_network, _savedmodel_alias)
    assert set(paths) == set(expected)
    read, shapes = open_official(folder)
    for name, value in expected.items():
        np.testing.assert_array_equal(read(NET + name), value)
        assert shapes[NET + name] == value.shape
    assert spec_bounds(folder / "policy_specs.pbtxt")["world_vector"] == (3, -2.0, 2.0)


def test_the_released_savedmodel_and_spec():
    """rt1main's own SavedModel variables (its index: the same 732 network tensors as its tf.train.Checkpoint,
    as ``model_variables/N``) and its action spec; without ``git lfs pull`` the error says so."""
    from lerobot_rt1.google.convert import ACTION_SPEC, open_official, released_spec
    from lerobot_rt1.google.policy_specs import spec_bounds

    folder = FIXTURES / "rt1_savedmodel/rt1main"
    saved = read_index(folder / "variables/variables.index")
    model = sorted(e.shape for k, e in saved.items() if k.startswith("model_variables/"))
    assert model == sorted(e.shape for k, e in read_index(INDEXES / "rt1main.index").items() if k.startswith(NET))
    spec = released_spec(spec_bounds(folder / "policy_specs.pbtxt"), "rt1main")
    assert {k: v[0] for k, v in spec.items()} == {k: v[0] for k, v in ACTION_SPEC.items()}
    np.testing.assert_allclose([v[1:] for v in spec.values()], [v[1:] for v in ACTION_SPEC.values()], rtol=1e-7)
    with pytest.raises(BundleError, match="Git LFS pointer"):
        open_official(folder)
