"""Writes ``tests/fixtures/resize_with_pad.npz``: camera frames of other sizes than 256x320 as the official
RT-1 callers prepare them, ``tf.cast(tf.image.resize_with_pad(frame, 256, 320), tf.uint8)``.

Run with TensorFlow installed (outside the project's environment): ``python tests/tools/resize_with_pad_fixture.py``.
The frames themselves come from ``frames()`` (numpy only), so the test rebuilds them without the file."""

from pathlib import Path

import numpy as np

SIZES = [(480, 640), (224, 224), (120, 400)]
OUT = Path(__file__).parents[1] / "fixtures/resize_with_pad.npz"


def frames() -> dict[str, np.ndarray]:
    """Smooth uint8 (H, W, 3) frames with sharp edges, one per size: gradients, rings and a checker block."""
    out = {}
    for h, w in SIZES:
        y, x = np.mgrid[0:h, 0:w].astype(np.float64)
        r = 127.5 + 127.5 * np.sin(x / 7.0 + y / 11.0)
        g = 255.0 * (x + 2 * y) / (w + 2 * h)
        b = 127.5 + 127.5 * np.cos(np.hypot(x - w / 3, y - h / 2) / 5.0)
        b[(x // 16 + y // 16) % 2 == 0] = 255.0 * (y[(x // 16 + y // 16) % 2 == 0] < h / 2)
        out[f"{h}x{w}"] = np.stack([r, g, b], axis=-1).round().clip(0, 255).astype(np.uint8)
    return out


def main() -> None:
    import tensorflow as tf

    padded = {name: tf.cast(tf.image.resize_with_pad(frame, 256, 320), tf.uint8).numpy()
              for name, frame in frames().items()}
    np.savez_compressed(OUT, **padded, tensorflow_version=np.array(tf.__version__))
    print(f"wrote {OUT} ({', '.join(padded)}) with TensorFlow {tf.__version__}")


if __name__ == "__main__":
    main()
