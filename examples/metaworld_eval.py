"""`lerobot-eval` for MetaWorld at half the CPU, with the frames every policy was trained on.

    MUJOCO_GL=egl python examples/metaworld_eval.py --observation-size=96 --max-episode-steps=250 \
        --policy.path=outputs/train/checkpoints/last/pretrained_model --env.type=metaworld \
        --env.task=reach-v3 --eval.n_episodes=10 --eval.batch_size=1 --seed=10000 --output_dir=outputs/eval

Every other argument is `lerobot-eval`'s, and LeRobot's own evaluation loop runs. What changes:

- The episode videos reuse the frame that was rendered for the policy's observation. `lerobot-eval`
  renders the scene a second time for each video frame, and a 480x480 MuJoCo frame costs ~110 ms on
  2 CPU cores; the scene has not moved in between, so the pixels are the same (`tests/test_examples.py`
  checks this), at half the cost.
- `--observation-size=N` hands the policy the 480x480 frame resized to NxN with the resize
  `record_metaworld_demos.py` stored its demonstrations with, so a policy sees in evaluation the pixels
  it was trained on. RT-1 resizes to its `image_size` itself with the same resize (for RT-1 this only
  rounds to uint8 first, as its demonstrations were rounded); LeRobot's ACT has no resize and would be
  fed 480x480 frames after training on 96x96 ones, and Diffusion Policy's `resize_shape` resizes with
  antialiasing, other pixels than the demonstrations'. The videos keep the full frame.
  `--observation-crop=TOP,LEFT,HEIGHT,WIDTH` keeps that window of the frame before the resize, as
  `record_metaworld_demos.py --crop` did.
- `--no-shadows` renders without MuJoCo's shadows and reflections, as `record_metaworld_demos.py
  --no-shadows` recorded (about 3x cheaper a frame on a CPU); `--no-multisampling` with it also without
  anti-aliasing (another ~2x), as `--no-multisampling` recorded; `--no-reflections` keeps the shadows and
  drops only the floor reflections (with `--no-multisampling`: the study's `--render shadows`), and
  `--shadow-size=N` draws the shadows from an N-texel map, as `--shadow-size` recorded.
- `--max-episode-steps=N` ends an episode after N steps instead of MetaWorld's fixed 500 (LeRobot
  0.6.1's `--env.episode_length` does not reach `MetaworldEnv`). A solved episode ends when it is
  solved either way, so a cap changes only how long a failure may keep trying; use the same cap for
  every policy you compare.
"""

from __future__ import annotations

import sys
from pathlib import Path

from lerobot.envs.metaworld import MetaworldEnv

sys.path.insert(0, str(Path(__file__).parent))
from record_metaworld_demos import check_shadow_size, is_lerobot_render, resize, set_render  # noqa: E402
from scheduling import quiet_torchcodec_warning

ERROR = f"{Path(__file__).name}: error: "  # a command-line error is this one line

def patch_metaworld_env(max_episode_steps: int | None = None, observation_size: int | None = None,
                        crop: tuple[int, int, int, int] | None = None, shadows: bool = True,
                        multisampling: bool = True, reflections: bool | None = None,
                        shadow_size: int | None = None) -> None:
    """Change ``MetaworldEnv`` in this process (and the env workers it forks): ``render()`` returns the
    full frame of the latest observation instead of rendering again, episodes last at most
    ``max_episode_steps`` (None: MetaWorld's 500), and the ``pixels`` observation is resized to
    ``observation_size`` squared (None: 480x480 as rendered), from the window ``crop`` = (top, left,
    height, width) of the frame (None: all of it); ``shadows``, ``reflections`` (None: as ``shadows``),
    ``multisampling`` and ``shadow_size`` as ``set_render``."""
    reflections = shadows if reflections is None else reflections
    if crop is not None and observation_size is None:
        raise ValueError("a crop needs an observation size to resize the window to")
    if not hasattr(MetaworldEnv, "_lerobot_methods"):
        MetaworldEnv._lerobot_methods = (MetaworldEnv.__init__, MetaworldEnv._format_raw_obs, MetaworldEnv.render,
                                         MetaworldEnv._ensure_env)
    init, format_obs, render_scene, ensure_env = MetaworldEnv._lerobot_methods

    def __init__(self, *args, **kwargs):
        if observation_size is not None:
            kwargs.update(observation_width=observation_size, observation_height=observation_size)
        init(self, *args, **kwargs)
        if max_episode_steps is not None:
            self._max_episode_steps = max_episode_steps

    def _ensure_env(self):
        first = self._env is None
        ensure_env(self)
        if first and not is_lerobot_render(shadows, reflections, multisampling, shadow_size):
            set_render(self, shadows, reflections, multisampling, shadow_size)

    def _format_raw_obs(self, raw_obs):
        observation = format_obs(self, raw_obs)
        self._observed_frame = observation["pixels"]  # LeRobot's own copy, flipped as render() flips it
        if observation_size is not None:
            observation["pixels"] = resize(observation["pixels"], observation_size, crop)
        return observation

    def render(self):
        frame = getattr(self, "_observed_frame", None)
        return frame if frame is not None else render_scene(self)

    MetaworldEnv.__init__, MetaworldEnv._format_raw_obs, MetaworldEnv.render = __init__, _format_raw_obs, render
    MetaworldEnv._ensure_env = _ensure_env


def restore_metaworld_env() -> None:
    """Undo ``patch_metaworld_env`` in this process (envs made from now on are LeRobot's own again)."""
    if hasattr(MetaworldEnv, "_lerobot_methods"):
        (MetaworldEnv.__init__, MetaworldEnv._format_raw_obs, MetaworldEnv.render,
         MetaworldEnv._ensure_env) = MetaworldEnv._lerobot_methods


def main(argv: list[str]) -> None:
    quiet_torchcodec_warning()
    options = {"--max-episode-steps": None, "--observation-size": None, "--shadow-size": None}
    crop, shadows, reflections, multisampling, rest = None, True, True, True, []
    for arg in argv:
        name, _, value = arg.partition("=")
        if name == "--no-shadows":
            shadows = reflections = False
        elif name == "--no-reflections":
            reflections = False
        elif name == "--no-multisampling":
            multisampling = False
        elif name == "--observation-crop":
            parts = value.split(",")
            if len(parts) != 4 or not all(p.isdigit() for p in parts):
                raise SystemExit(f"{ERROR}--observation-crop must be TOP,LEFT,HEIGHT,WIDTH (4 integers), got {value!r}")
            crop = tuple(map(int, parts))
        elif name in options:
            if not value.isdigit() or int(value) < 1:
                raise SystemExit(f"{ERROR}{name} must be a positive integer, got {value!r}")
            options[name] = int(value)
        else:
            rest.append(arg)
    if crop is not None and options["--observation-size"] is None:
        raise SystemExit(f"{ERROR}--observation-crop needs --observation-size (the size the window is resized to)")
    if not multisampling and shadows and reflections:
        raise SystemExit(f"{ERROR}--no-multisampling goes with --no-shadows or --no-reflections (as "
                         "record_metaworld_demos.py records)")
    try:
        check_shadow_size(shadows, options["--shadow-size"])
    except ValueError as error:
        raise SystemExit(f"{ERROR}--shadow-size: {error}") from None
    patch_metaworld_env(options["--max-episode-steps"], options["--observation-size"], crop, shadows, multisampling,
                        reflections, options["--shadow-size"])
    from lerobot.scripts.lerobot_eval import main as lerobot_eval

    sys.argv = [sys.argv[0], *rest]
    lerobot_eval()


if __name__ == "__main__":
    main(sys.argv[1:])
