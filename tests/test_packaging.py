"""The package's declared dependencies are what its code imports: every third-party import is declared (in
the dependencies, or in the extra of the tool that needs it), and no dependency is declared in vain."""

import ast
import re
import sys
import tomllib
from importlib.metadata import packages_distributions
from pathlib import Path

ROOT = Path(__file__).parents[1]
# imports that only one optional tool makes: the extra that installs them, and their distributions' names
OPTIONAL = {"matplotlib": ("visualize", {"matplotlib"}), "tensorflow": ("tfhub", {"tensorflow", "tensorflow-cpu"}),
            "grpc": ("async", {"grpcio"})}


def _name(requirement: str) -> str:
    return re.split(r"[\[<>=!~ ;]", requirement, maxsplit=1)[0].lower().replace("_", "-")


def _imports() -> set[str]:
    names = set()
    for path in (ROOT / "lerobot_rt1").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names |= {alias.name.split(".")[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return {n for n in names if n not in sys.stdlib_module_names and n != "lerobot_rt1"}


def test_every_import_is_declared_and_every_dependency_imported():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    declared = {_name(r) for r in project["dependencies"]}
    extras = {extra: {_name(r) for r in reqs} for extra, reqs in project["optional-dependencies"].items()}
    distributions = {k: {_name(d) for d in v} for k, v in packages_distributions().items()}
    imported = _imports()
    for module in imported:
        dists = distributions.get(module, {module})
        if module in OPTIONAL:
            extra, names = OPTIONAL[module]
            # declared in its extra, directly or through LeRobot's extra of the same name
            assert (dists | names) & extras[extra] or "lerobot" in extras[extra], (module, extra)
        else:
            assert dists & declared, f"`{module}` is imported by lerobot_rt1 but no dependency provides it"
    provided = {d for module in imported for d in distributions.get(module, {module})}
    assert declared <= provided, f"declared but never imported: {sorted(declared - provided)}"


def test_torch_and_torchvision_ranges_are_lerobots():
    from importlib.metadata import requires

    from packaging.requirements import Requirement

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    for name, versions in (("torch", ("2.4", "2.6", "2.7.0", "2.11.1", "2.12.0")),
                           ("torchvision", ("0.21", "0.22.0", "0.26.1", "0.27.0"))):
        ours = next(Requirement(r) for r in project["dependencies"] if _name(r) == name)
        theirs = next(Requirement(r) for r in requires("lerobot") if _name(r) == name and "extra" not in r)
        assert [v in ours.specifier for v in versions] == [v in theirs.specifier for v in versions], (ours, theirs)


def test_readme_is_a_short_guide_whose_links_resolve():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 250
    assert "bash scripts/quickstart.sh" in text and "bash scripts/test.sh" in text
    for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text):
        if not target.startswith("http"):
            assert (ROOT / target).exists(), f"README.md links to {target}, which does not exist"
    # every command line it names is installed by the package
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert set(re.findall(r"`(lerobot-rt1-[a-z-]+)", text)) <= set(scripts)
