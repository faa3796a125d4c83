import pytest
import torch
from helpers import assert_same_tokens, tiny_config, window_logits
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_rt1 import RT1Config, RT1Policy
from lerobot_rt1.modeling_rt1 import OBS_INSTRUCTION

CAM = "observation.images.cam"


def window_batch(b=2, t=6, a=3, hw=(48, 64), cams=(CAM,), seed=0):
    g = torch.Generator().manual_seed(seed)
    batch = {cam: torch.rand(b, t, 3, *hw, generator=g) for cam in cams}
    batch[OBS_INSTRUCTION] = torch.randn(b, 512, generator=g)
    batch["action.tokens"] = torch.randint(0, 256, (b, t, a), generator=g)
    batch["action_is_pad"] = torch.zeros(b, t, dtype=torch.bool)
    return batch


def trained_like(policy):
    """Perturb the zero-initialised FiLM layers so instruction conditioning is active."""
    with torch.no_grad():
        for film in [*policy.model.vision.films, policy.model.vision.proj_film]:
            film.mult.weight.normal_(std=0.02)
            film.add.weight.normal_(std=0.02)
    return policy.eval()


def logits(policy, batch):
    with torch.no_grad():
        images = [batch[k] for k in policy.config.image_features]
        return policy.model(images, batch[OBS_INSTRUCTION], action_tokens=batch["action.tokens"])


def test_changing_a_later_frame_leaves_earlier_steps_unchanged():
    policy = trained_like(RT1Policy(tiny_config()))
    batch = window_batch()
    before = logits(policy, batch)
    batch[CAM][:, 4] = torch.rand_like(batch[CAM][:, 4])
    after = logits(policy, batch)
    torch.testing.assert_close(after[:, :4], before[:, :4])
    assert not torch.allclose(after[:, 4:], before[:, 4:])


def test_action_token_inputs_change_nothing():
    policy = trained_like(RT1Policy(tiny_config()))
    batch = window_batch()
    before = logits(policy, batch)
    batch["action.tokens"] = torch.randint(0, 256, batch["action.tokens"].shape)
    torch.testing.assert_close(logits(policy, batch), before, rtol=0, atol=0)


def test_autoregressive_ablation_uses_previous_action_tokens():
    policy = trained_like(RT1Policy(tiny_config(autoregressive=True)))
    batch = window_batch()
    before = logits(policy, batch)
    batch["action.tokens"][:, -1, 1] = (batch["action.tokens"][:, -1, 1] + 7) % 256
    after = logits(policy, batch)
    torch.testing.assert_close(after[:, :, :2], before[:, :, :2])  # dims 0, 1 of the last step
    assert not torch.allclose(after[:, -1, 2:], before[:, -1, 2:])  # dims after the changed token


def test_default_config_is_rt1_size_and_runs_full_size_forward():
    config = RT1Config(pretrained_backbone_weights=None, device="cpu")
    config.input_features = {CAM: PolicyFeature(FeatureType.VISUAL, (3, 256, 320))}
    config.output_features = {"action": PolicyFeature(FeatureType.ACTION, (11,))}
    policy = RT1Policy(config).eval()
    count = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
    total = count(policy)
    print(f"RT-1 parameters: total {total / 1e6:.2f} M, image tokenizer "
          f"{(count(policy.model.vision) + count(policy.model.token_learner)) / 1e6:.2f} M, "
          f"transformer {count(policy.model.transformer) / 1e6:.2f} M")
    assert 34e6 < total < 36e6  # RT-1: 35 M = 16 M tokenizer + 19 M transformer
    assert 15e6 < count(policy.model.vision) + count(policy.model.token_learner) < 16.5e6
    assert 18.5e6 < count(policy.model.transformer) < 20e6
    assert policy.model.transformer.position.num_embeddings == 6 * (8 + 11) == 114
    with torch.no_grad():
        out = policy.model([torch.rand(1, 6, 3, 256, 320)], torch.randn(1, 512))
    assert out.shape == (1, 6, 11, 256) and torch.isfinite(out).all()


@pytest.mark.parametrize("kw", [{}, {"autoregressive": True}, {"use_state": True}])
def test_select_action_matches_recomputing_the_window(kw):
    config = tiny_config(state_dim=2 if kw.get("use_state") else None, **kw)
    policy = trained_like(RT1Policy(config))
    g = torch.Generator().manual_seed(1)
    frames = torch.rand(10, 2, 3, 48, 64, generator=g)
    states = torch.randn(10, 2, 2, generator=g)
    instruction = torch.randn(2, 512, generator=g)
    policy.reset()
    for step in range(10):
        obs = {CAM: frames[step], OBS_INSTRUCTION: instruction, "observation.state": states[step]}
        streamed_logits_tokens = policy.select_action(obs)
        # The same step from the full 6-frame window, the first frame repeated as the dataset pads.
        idx = [max(0, i) for i in range(step - 5, step + 1)]
        window = {CAM: frames[idx].transpose(0, 1), OBS_INSTRUCTION: instruction,
                  "observation.state": states[idx].transpose(0, 1)}
        if kw.get("autoregressive"):
            assert streamed_logits_tokens.shape == (2, 3) and streamed_logits_tokens.dtype == torch.long
            continue  # its past actions are its own predictions: no window to recompute from
        assert_same_tokens(streamed_logits_tokens, window_logits(policy, window))
    if not kw.get("autoregressive"):
        # The streamed token history equals the encoder run on the whole window.
        with torch.no_grad():
            full = policy.model.encode_frames([window[CAM]], instruction, window["observation.state"])
        # (frame by frame against one batch: the kernels may round differently on another CPU)
        torch.testing.assert_close(policy.history.tokens, full, rtol=1e-4, atol=1e-4)


def test_loss_is_masked_by_action_is_pad():
    policy = RT1Policy(tiny_config()).train()
    torch.manual_seed(0)
    batch = window_batch()
    batch["action_is_pad"][:, :3] = True
    loss, info = policy.forward(batch)
    assert set(info) >= {"ce", "token_acc"} and all(isinstance(v, float) for v in info.values())
    loss.backward()
    # Targets of padded steps do not enter the loss.
    policy.eval()
    l1, _ = policy.forward(batch)
    batch["action.tokens"][:, :3] = (batch["action.tokens"][:, :3] + 11) % 256
    l2, _ = policy.forward(batch)
    torch.testing.assert_close(l1, l2)
    per_sample, _ = policy.forward(batch, reduction="none")
    assert per_sample.shape == (2,)
    torch.testing.assert_close(per_sample.mean(), l2)


def test_every_parameter_gets_a_gradient():
    # No unused parameters: DDP-safe, and no dead action-token embedding in the default model.
    for kw in ({}, {"autoregressive": True}, {"use_state": True}):
        policy = RT1Policy(tiny_config(state_dim=2, **kw)).train()
        batch = window_batch()
        batch["observation.state"] = torch.randn(2, 6, 2)
        loss, _ = policy.forward(batch)
        loss.backward()
        unused = [n for n, p in policy.named_parameters() if p.grad is None]
        assert not unused, unused


def test_two_cameras_each_tokenized_separately():
    cams = (CAM, "observation.images.wrist")
    policy = RT1Policy(tiny_config(cameras=cams)).eval()
    assert policy.config.tokens_per_frame == 2 * 4
    batch = window_batch(cams=cams)
    assert logits(policy, batch).shape == (2, 6, 3, 256)
    instruction = batch[OBS_INSTRUCTION]
    with torch.no_grad():
        tokens = policy.model.encode_frames([batch[CAM], batch[cams[1]]], instruction)
        other_wrist = policy.model.encode_frames([batch[CAM], torch.rand_like(batch[cams[1]])], instruction)
    # each camera has its own 4 tokens a frame: a new wrist frame changes the wrist's tokens only
    assert tokens.shape == (2, 6, 8, policy.config.dim_model)
    torch.testing.assert_close(other_wrist[:, :, :4], tokens[:, :, :4], rtol=0, atol=0)
    assert (other_wrist[:, :, 4:] - tokens[:, :, 4:]).abs().amax(dim=-1).min() > 0


def test_last_frame_readout_equals_full_pass():
    policy = trained_like(RT1Policy(tiny_config()))
    batch = window_batch()
    with torch.no_grad():
        frames = policy.model.encode_frames([batch[CAM]], batch[OBS_INSTRUCTION])
        full = policy.model.decode(frames)
        last = policy.model.decode(frames, last_frame_only=True)
    assert last.shape == (2, 1, 3, 256)
    torch.testing.assert_close(last[:, 0], full[:, -1])


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
def test_mixed_precision_forward_backward_and_inference(dtype):
    # What `--policy.use_amp=true` does (LeRobot autocasts forward); run here on the CPU.
    policy = RT1Policy(tiny_config()).train()
    batch = window_batch()
    with torch.autocast("cpu", dtype=dtype):
        loss, info = policy.forward(batch)
    assert loss.dtype == torch.float32 and torch.isfinite(loss)
    loss.backward()
    assert all(torch.isfinite(p.grad).all() for p in policy.parameters() if p.grad is not None)
    policy.eval()
    with torch.inference_mode(), torch.autocast("cpu", dtype=dtype):
        tokens = policy.select_action({CAM: torch.rand(2, 3, 48, 64), OBS_INSTRUCTION: torch.randn(2, 512)})
    assert tokens.shape == (2, 3) and tokens.dtype == torch.long


def test_observations_without_an_instruction_get_the_default_one():
    # the preprocessor marks observations without a `task`; the policy gives them `instruction`, else its one
    # training task, else (several tasks) refuses naming the routes; made without tasks (a converted Google
    # checkpoint): a zero vector, as the official callers pass, not the embedding of an empty string
    from types import SimpleNamespace

    from lerobot_rt1.instruction_embedding import shared_embedder
    from lerobot_rt1.modeling_rt1 import OBS_NO_INSTRUCTION

    config = tiny_config(n_obs_steps=2)
    meta = SimpleNamespace(fps=15, tasks=["open the drawer"])
    policy = trained_like(RT1Policy(config, dataset_meta=meta))
    assert policy.config.dataset_tasks == ["open the drawer"] and policy.config.dataset_fps == 15.0
    assert policy.config is config  # recorded in the config make_policy filled (config.json = train_config.json)
    frame = torch.rand(2, 3, 48, 64)

    def step(policy, texts, missing=None):
        batch = {CAM: frame, OBS_INSTRUCTION: shared_embedder()(texts)}
        if missing is not None:
            batch[OBS_NO_INSTRUCTION] = torch.tensor(missing)
        policy.reset()
        return policy.step_logits(batch)

    torch.testing.assert_close(step(policy, ["open the drawer", ""], [False, True]),
                               step(policy, ["open the drawer", "open the drawer"]))
    policy.config.instruction = "close the drawer"
    torch.testing.assert_close(step(policy, ["", ""], [True, True]), step(policy, ["close the drawer"] * 2))
    assert not torch.allclose(step(policy, ["close the drawer"] * 2), step(policy, ["open the drawer"] * 2))
    several = trained_like(RT1Policy(tiny_config(n_obs_steps=2), dataset_meta=SimpleNamespace(fps=3, tasks=["a", "b"])))
    with pytest.raises(ValueError, match=r"trained on 2 tasks \('a', 'b'\)\. Give it one: --policy.instruction="):
        step(several, ["", "b"], [True, False])
    several.config.instruction = "a"
    torch.testing.assert_close(step(several, ["", "b"], [True, False]), step(several, ["a", "b"]))
    fresh = trained_like(RT1Policy(tiny_config(n_obs_steps=2)))
    zero = {CAM: frame, OBS_INSTRUCTION: torch.zeros(2, 512)}
    fresh.reset()
    torch.testing.assert_close(step(fresh, ["", ""], [True, True]), fresh.step_logits(zero))
    assert not torch.allclose(step(fresh, ["", ""], [True, True]), step(fresh, ["", ""]))
