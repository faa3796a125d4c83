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


def test_package_imports_have_no_circle():
    """The package's own imports (at module level or inside functions) form no cycle."""
    import ast
    from pathlib import Path

    package = Path(__file__).parents[1] / "lerobot_rt1"
    graph = {}
    for path in package.rglob("*.py"):
        name = ".".join(("lerobot_rt1", *path.relative_to(package).with_suffix("").parts)).removesuffix(".__init__")
        imports = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("lerobot_rt1"):
                imports.add(node.module)
            elif isinstance(node, ast.Import):
                imports |= {a.name for a in node.names if a.name.startswith("lerobot_rt1")}
        graph[name] = imports - {"lerobot_rt1"}  # (the package's __init__ only re-exports)
    assert len(graph) > 20

    def visit(module, path):
        assert module not in path, f"import circle: {' -> '.join([*path, module])}"
        for dependency in graph.get(module, ()):
            visit(dependency, [*path, module])

    for module in graph:
        visit(module, [])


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


def test_policy_config_annotation_is_the_config_class():
    # LeRobot's own test_get_policy_and_config_classes reads the `config` annotation as a class
    import inspect

    from lerobot.policies.factory import get_policy_class, make_policy_config

    import lerobot_rt1  # noqa: F401

    policy_cls, config = get_policy_class("rt1"), make_policy_config("rt1")
    annotation = inspect.signature(policy_cls.__init__).parameters["config"].annotation
    assert policy_cls.name == "rt1" and isinstance(annotation, type) and issubclass(config.__class__, annotation)


def test_processors_from_a_config_whose_features_are_not_filled_yet():
    # LeRobot's test_policy builds the processors before make_policy fills the features: they work, checking
    # no cameras or state, formatting every frame, tokenizing actions of the size they come with
    import torch
    from lerobot.policies.factory import make_policy_config, make_pre_post_processors
    from lerobot.utils.constants import ACTION_TOKENS

    import lerobot_rt1  # noqa: F401

    pre, post = make_pre_post_processors(make_policy_config("rt1", device="cpu"), None)
    batch = pre({"observation.images.cam": torch.randint(0, 256, (2, 48, 64, 3), dtype=torch.uint8),
                 "action": torch.tensor([[-1.0, 0.0, 1.0], [0.5, -0.5, 0.0]]), "task": ["a", "b"]})
    image = batch["observation.images.cam"]
    assert image.dtype == torch.float32 and image.shape == (2, 3, 48, 64) and float(image.max()) <= 1.0
    assert batch["observation.language.embedding"].shape == (2, 512)
    tokens = batch[ACTION_TOKENS]
    assert tokens.shape == (2, 3) and tokens[0].tolist() == [0, 128, 255]
    torch.testing.assert_close(post(tokens), torch.tensor([[-1.0, 0.0, 1.0], [0.5, -0.5, 0.0]]), atol=1.01 / 256,
                               rtol=0)
