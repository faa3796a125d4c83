"""LeRobot finds the plugin by its distribution name (its command lines' discovery), a library user by
importing it; installing it runs nothing at interpreter start."""

import subprocess
import sys
import sysconfig
from importlib.metadata import distribution
from pathlib import Path


def run(code: str) -> str:
    return subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout


def test_distribution_name_is_the_discovery_name():
    assert distribution("lerobot_policy_rt1").metadata["Name"] == "lerobot_policy_rt1"


def test_installing_runs_nothing_at_interpreter_start():
    # no .pth hook, no import finder: a fresh interpreter (pip's, say) has not loaded RT-1 or LeRobot
    out = run(
        "import sys\n"
        "print(sorted(m for m in sys.modules if m.startswith(('lerobot', 'torch'))))\n"
        "print([type(f).__module__ for f in sys.meta_path if 'rt1' in type(f).__module__])\n"
    )
    assert out.split("\n")[:2] == ["[]", "[]"]
    site = Path(sysconfig.get_paths()["purelib"])
    assert not [p.name for p in site.glob("*.pth") if "rt1" in p.read_text() and "_editable_impl" not in p.name]


def test_get_policy_class_after_importing_the_plugin():
    out = run(
        "import lerobot_rt1\n"
        "from lerobot.policies.factory import get_policy_class; print(get_policy_class('rt1').__name__)"
    )
    assert out.strip() == "RT1Policy"


def test_registration_through_lerobots_plugin_discovery():
    out = run(
        "from lerobot.utils.import_utils import register_third_party_plugins\n"
        "register_third_party_plugins()\n"
        "from lerobot.configs.policies import PreTrainedConfig\n"
        "from lerobot.processor import ProcessorStepRegistry\n"
        "print('rt1' in PreTrainedConfig.get_known_choices())\n"
        "print(sorted(n for n in ProcessorStepRegistry.list() if n.startswith('rt1')))\n"
    )
    assert out.split("\n")[0] == "True"
    assert "rt1_action_detokenizer" in out and "rt1_action_tokenizer" in out and "rt1_instruction_embedding" in out


def test_alias_and_real_name_register_once():
    out = run(
        "import lerobot_policy_rt1, lerobot_rt1, importlib\n"
        "import lerobot_policy_rt1 as a\n"
        "assert a.RT1Policy is lerobot_rt1.RT1Policy\n"
        "from lerobot.policies.factory import make_policy_config\n"
        "print(type(make_policy_config('rt1', pretrained_backbone_weights=None)).__name__)\n"
    )
    assert out.strip() == "RT1Config"


def test_config_module_imports_no_model_code():
    # the config is read by LeRobot's parsers: it imports what LeRobot's own configs import, not the network
    out = run(
        "import importlib.util, sys, types\n"
        "import lerobot.configs, lerobot.optim, lerobot.utils.constants\n"
        "before = set(sys.modules)\n"
        "spec = importlib.util.find_spec('lerobot_rt1')\n"
        "package = types.ModuleType('lerobot_rt1'); package.__path__ = list(spec.submodule_search_locations)\n"
        "sys.modules['lerobot_rt1'] = package  # the package's __init__ (which imports the policy) not run\n"
        "import lerobot_rt1.configuration_rt1\n"
        "print(sorted(m for m in set(sys.modules) - before if m.startswith(('torch', 'lerobot'))))\n"
    )
    assert out.strip() == ("['lerobot_rt1', 'lerobot_rt1.configuration_rt1', 'lerobot_rt1.cpu_features', "
                           "'lerobot_rt1.optim']")


def test_policy_server_leaves_lerobots_served_types_alone(lerobot_policy_server):
    from lerobot.async_inference import constants

    policy_server = lerobot_policy_server

    from lerobot_rt1.policy_server import _server_class

    before = list(constants.SUPPORTED_POLICIES)
    server = _server_class()
    assert issubclass(server, policy_server.PolicyServer)
    assert constants.SUPPORTED_POLICIES == before and "rt1" not in policy_server.SUPPORTED_POLICIES


def test_policy_server_names_what_a_lerobot_release_lacks(monkeypatch, lerobot_policy_server):
    import lerobot
    import pytest

    policy_server = lerobot_policy_server

    from lerobot_rt1.policy_server import _server_class

    monkeypatch.delattr(policy_server.PolicyServer, "_time_action_chunk")
    with pytest.raises(RuntimeError) as error:
        _server_class()
    message = str(error.value)
    assert "\n" not in message and f"lerobot {lerobot.__version__}" in message
    assert "PolicyServer._time_action_chunk" in message and "PolicyServer._predict_action_chunk" not in message
