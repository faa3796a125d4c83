import os
import sys
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # before anything imports huggingface_hub
os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(1, str(Path(__file__).parents[1] / "examples"))  # the scripts' launcher and real-time guard
sys.path.insert(2, str(Path(__file__).parent / "robot_plugin"))  # the simulated SO-100, installed or not

import pytest  # noqa: E402
from scheduling import current_scheduling  # noqa: E402

AT_START = current_scheduling()


@pytest.fixture(autouse=True)
def _no_realtime_leak():
    """No test (or fixture) may leave the test process at another scheduling class than it started
    with: as root, LeRobot's video encoder switches its thread to SCHED_FIFO, and every helper that
    writes videos must undo that."""
    yield
    now = current_scheduling()
    assert now == AT_START, f"the test process's (policy, priority) changed from {AT_START} to {now}"


def pytest_collection_modifyitems(config, items):
    """The slow tests first, the examples' (the longest) before the others, so that parallel workers
    (`scripts/test.sh` runs pytest-xdist) start the long runs at once and end together."""
    items.sort(key=lambda item: (item.get_closest_marker("slow") is None, item.path.name != "test_examples.py"))


@pytest.fixture
def lerobot_policy_server(tmp_path, monkeypatch):
    """LeRobot's ``policy_server`` module, first imported with the test's own folder as the working
    directory: its class-level logger writes ``./logs`` (never into the checkout)."""
    monkeypatch.chdir(tmp_path)
    from lerobot.async_inference import policy_server

    return policy_server


@pytest.fixture(scope="module")
def converted(tmp_path_factory) -> Path:
    """The parity harness's rt1main weights (``tests/parity/``) as a TensorFlow checkpoint bundle, converted by
    the command line (``python -m lerobot_rt1.google.convert``)."""
    sys.path.insert(0, str(Path(__file__).parent / "tools"))
    from test_parity_fixture import official_weights
    from tf_bundle_writer import write_bundle

    from lerobot_rt1.google.convert import main

    weights, _ = official_weights()
    root = tmp_path_factory.mktemp("official")
    write_bundle(root / "rt1main" / "ckpt-0", weights)
    main([str(root / "rt1main"), str(root / "converted")])
    return root / "converted"
