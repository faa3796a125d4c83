"""LeRobot must find the plugin by itself, in a fresh interpreter, with nothing imported by hand."""

import subprocess
import sys
from importlib.metadata import distribution


def run(code: str) -> str:
    return subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout


def test_distribution_name_is_the_discovery_name():
    assert distribution("lerobot_policy_rt1").metadata["Name"] == "lerobot_policy_rt1"


def test_get_policy_class_in_a_fresh_interpreter():
    out = run(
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
