"""What the official RT-1 callers do to a camera frame before the network sees it.

Google's released policies were trained on 256x320 frames. The callers that run them on other cameras
(SimplerEnv's RT-1 wrapper, the Open X-Embodiment colab) first fit the frame into 256x320 with TensorFlow's
``tf.image.resize_with_pad`` (aspect ratio kept, bilinear, zero bars centred), cast it back to uint8
(truncating), and hand that to the network, which resizes to its 300x300 input. ``resize_with_pad`` here
does the same in PyTorch; ``RT1Config.frame_preprocessing="resize_with_pad"`` applies it in the
preprocessor (a converted Google checkpoint's default).
"""

import math

import torch
import torch.nn.functional as F
from torch import Tensor


def resize_with_pad(frames: Tensor, height: int, width: int) -> Tensor:
    """uint8 frames (..., 3, H, W) -> uint8 (..., 3, height, width): scaled by the largest factor that fits,
    bilinear with half-pixel centres and no antialiasing (``tf.image.resize``'s default), placed at the
    offsets TensorFlow computes (half the float margin, floored), zero elsewhere, truncated to uint8."""
    if frames.dtype != torch.uint8:
        raise TypeError(f"resize_with_pad takes uint8 frames, got {frames.dtype}.")
    h, w = frames.shape[-2:]
    if (h, w) == (height, width):
        return frames
    ratio = max(w / width, h / height)
    new_h, new_w = math.floor(h / ratio), math.floor(w / ratio)
    top = max(0, math.floor((height - h / ratio) / 2))
    left = max(0, math.floor((width - w / ratio) / 2))
    flat = frames.reshape(-1, *frames.shape[-3:]).float()
    resized = F.interpolate(flat, size=(new_h, new_w), mode="bilinear", align_corners=False, antialias=False)
    out = torch.zeros(flat.shape[0], flat.shape[1], height, width)
    out[..., top:top + new_h, left:left + new_w] = resized
    # tf.cast(float -> uint8) truncates towards zero; bilinear weights keep values in [0, 255]
    return out.clamp(0, 255).to(torch.uint8).reshape(*frames.shape[:-2], height, width)


__all__ = ["resize_with_pad"]
