"""RT-1's training augmentation: a random shift by zero-padding and cropping back to size.

The official code pads a 256x320 frame by 20 px top/bottom and 50 px left/right and random-crops it
back to 256x320 (``convert_dtype_and_crop_images(..., pad_then_crop=True)``); evaluation frames are
left unchanged. Here the padding is a fraction of the frame size, so any resolution works, and all
frames of one sample's history get the same shift.
"""

import torch
import torch.nn.functional as F
from torch import Tensor


def random_shift(images: Tensor, pad_fraction: tuple[float, float]) -> Tensor:
    """images: (B, T, C, H, W) -> (B, T, C, H, W), each sample shifted by up to pad_fraction * (H, W)."""
    b, t, c, h, w = images.shape
    pad_h, pad_w = round(pad_fraction[0] * h), round(pad_fraction[1] * w)
    if pad_h == 0 and pad_w == 0:
        return images
    padded = F.pad(images.flatten(1, 2), (pad_w, pad_w, pad_h, pad_h))
    top = torch.randint(0, 2 * pad_h + 1, (b,)).tolist()
    left = torch.randint(0, 2 * pad_w + 1, (b,)).tolist()
    crops = [padded[i, :, y : y + h, x : x + w] for i, (y, x) in enumerate(zip(top, left, strict=True))]
    return torch.stack(crops).view(b, t, c, h, w)
