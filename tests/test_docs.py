"""The documentation site's sources: the configuration reference covers every config group and option, and the
API reference's Sphinx roles become cross-references."""

import importlib.util
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "recipes" / "config"


def test_the_configuration_reference_names_every_group_choice_and_top_level_option():
    page = (ROOT / "docs" / "configuration.md").read_text()
    for group in sorted(p for p in CONFIG.iterdir() if p.is_dir()):
        assert f"`{group.name}`" in page, group.name
        for choice in sorted(group.glob("*.yaml")):
            assert f"`{choice.stem}`" in page or (group.name == "method" and choice.stem.startswith("fixed_0.")), (
                f"{group.name}/{choice.name}"
            )
    train = yaml.safe_load((CONFIG / "train.yaml").read_text())
    for key, value in train.items():
        if key in ("defaults", "hydra", "method"):
            continue
        names = [f"{key}.{k}" for k in value] if isinstance(value, dict) else [key]
        for name in names:
            assert f"`{name}`" in page, name


def _roles():
    spec = importlib.util.spec_from_file_location("sphinx_roles", ROOT / "docs" / "_ext" / "sphinx_roles.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize(
    "text,expected",
    [
        (
            ":class:`~torchrl_fpo.trainer.FPOTrainer`",
            '<autoref identifier="torchrl_fpo.trainer.FPOTrainer" optional><code>FPOTrainer</code></autoref>',
        ),
        (
            ":meth:`FPOTrainer.shutdown <torchrl_fpo.trainer.FPOTrainer.shutdown>`",
            '<autoref identifier="torchrl_fpo.trainer.FPOTrainer.shutdown" optional><code>FPOTrainer.shutdown</code>'
            "</autoref>",
        ),
        (
            ":func:`torchrl_fpo.envs.make_env`",
            '<autoref identifier="torchrl_fpo.envs.make_env" optional><code>torchrl_fpo.envs.make_env</code></autoref>',
        ),
        ("no role here, ``code`` stays", "no role here, ``code`` stays"),
    ],
)
def test_sphinx_roles_become_optional_cross_references(text, expected):
    assert _roles().convert(text) == expected
