"""The official callers' camera preparation for Google's checkpoints (``resize_with_pad`` to 256x320, then
uint8) against frames TensorFlow produced (``tests/fixtures/resize_with_pad.npz``, written by
``tests/tools/resize_with_pad_fixture.py``)."""

import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import tiny_config

from lerobot_rt1.frames import resize_with_pad
from lerobot_rt1.processor_rt1 import make_rt1_pre_post_processors

sys.path.insert(0, str(Path(__file__).parent / "tools"))
from resize_with_pad_fixture import OUT, frames  # noqa: E402

TENSORFLOW = np.load(OUT)


@pytest.mark.parametrize("name", list(frames()))
def test_resize_with_pad_is_tensorflows(name):
    frame = torch.from_numpy(frames()[name]).permute(2, 0, 1)
    ours = resize_with_pad(frame, 256, 320).permute(1, 2, 0).numpy()
    np.testing.assert_array_equal(ours, TENSORFLOW[name])


def test_the_preprocessor_pads_frames_as_the_official_callers():
    cam = "observation.images.image"
    config = tiny_config(cameras=(cam,), image_shape=(3, 480, 640), frame_preprocessing="resize_with_pad")
    pre, _ = make_rt1_pre_post_processors(config)
    frame = torch.from_numpy(frames()["480x640"]).permute(2, 0, 1)
    expected = torch.from_numpy(TENSORFLOW["480x640"]).permute(2, 0, 1).float() / 255
    for given in (frame, frame.float() / 255):  # uint8, and LeRobot's float frames
        out = pre({cam: given[None], "task": ["pick"]})[cam]
        torch.testing.assert_close(out[0], expected, rtol=0, atol=0)
    plain, _ = make_rt1_pre_post_processors(tiny_config(cameras=(cam,), image_shape=(3, 480, 640)))
    assert plain({cam: frame[None], "task": ["pick"]})[cam].shape[-2:] == (480, 640)  # the network resizes it


def test_a_converted_checkpoint_pads_by_default():
    from test_parity_fixture import official_weights

    from lerobot_rt1.google.convert import official_config

    _, shapes = official_weights()
    mean_var = (np.zeros(3), np.ones(3))
    config = official_config(shapes, mean_var)
    assert config.frame_preprocessing == "resize_with_pad" and tuple(config.frame_pad_size) == (256, 320)
