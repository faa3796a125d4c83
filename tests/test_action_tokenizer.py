import pytest
import torch

from lerobot_rt1.action_tokenizer import ActionTokenizer


@pytest.mark.parametrize("binning", ["uniform", "rt1_official"])
def test_bin_value_bin_is_identity(binning):
    tok = ActionTokenizer(3, 256, binning=binning)
    tokens = torch.arange(256).repeat(3, 1).T  # (256, 3): every token in every dim
    assert torch.equal(tok.tokenize(tok.detokenize(tokens)), tokens)


def test_uniform_round_trip_error_is_at_most_half_a_bin():
    tok = ActionTokenizer(2, 256)
    x = torch.linspace(-1, 1, 100_001).unsqueeze(1).repeat(1, 2)
    error = (tok.detokenize(tok.tokenize(x)) - x).abs().max().item()
    half_bin = (2 / 256) / 2
    assert error <= half_bin + 1e-6


def test_official_rule_decodes_to_lower_edge_within_one_bin():
    tok = ActionTokenizer(1, 256, binning="rt1_official")
    x = torch.linspace(-1, 1, 10_001).unsqueeze(1)
    decoded = tok.detokenize(tok.tokenize(x))
    assert (decoded <= x + 1e-6).all()  # lower edge: never above the value
    assert (x - decoded).max().item() <= 2 / 255 + 1e-6
    # The official x255-and-truncate formula, written out.
    scaled = (x.double() + 1) / 2 * 255
    away_from_edges = (scaled - scaled.round()).abs() > 1e-4
    assert torch.equal(tok.tokenize(x)[away_from_edges], scaled.floor().long()[away_from_edges])


@pytest.mark.parametrize("binning", ["uniform", "rt1_official"])
def test_end_values_map_to_end_bins_and_outliers_are_clipped(binning):
    tok = ActionTokenizer(2, 256, binning=binning)
    x = torch.tensor([[-1.0, 1.0], [-5.0, 7.0]])
    assert tok.tokenize(x).tolist() == [[0, 255], [0, 255]]
    assert tok.count_out_of_range(x) == 2


def test_discrete_dims_are_exact_class_tokens():
    tok = ActionTokenizer(3, 256, discrete_dims={0: 3, 2: 2})
    x = torch.tensor([[0.0, 0.5, 1.0], [2.0, -0.5, 0.0], [1.0, 1.0, 1.0]])
    tokens = tok.tokenize(x)
    assert tokens[:, 0].tolist() == [0, 2, 1] and tokens[:, 2].tolist() == [1, 0, 1]
    decoded = tok.detokenize(tokens)
    assert torch.equal(decoded[:, [0, 2]], x[:, [0, 2]])
    mask = tok.valid_logits_mask()
    assert mask[0].sum() == 3 and mask[1].sum() == 256 and mask[2].sum() == 2


def test_discrete_dim_rejects_non_class_values():
    tok = ActionTokenizer(2, 256, discrete_dims={1: 3})
    with pytest.raises(ValueError, match="Discrete action dim 1"):
        tok.tokenize(torch.tensor([[0.0, 0.4]]))
    with pytest.raises(ValueError, match="0..2"):
        tok.tokenize(torch.tensor([[0.0, 3.0]]))


def test_shape_and_config_errors():
    with pytest.raises(ValueError, match="3 dims"):
        ActionTokenizer(3).tokenize(torch.zeros(2, 4))
    with pytest.raises(ValueError, match="outside"):
        ActionTokenizer(3, discrete_dims={5: 2})
    with pytest.raises(ValueError, match="binning"):
        ActionTokenizer(3, binning="quantile")
