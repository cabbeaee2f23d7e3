"""Each package's public surface is explicit (``__all__``) and documented (STYLE.md item 11)."""

import importlib
import inspect

import pytest

PACKAGES = ["lexi_tabular", "lexi_deep"]


@pytest.mark.parametrize("package", PACKAGES)
def test_every_public_name_exists_and_has_a_docstring(package):
    mod = importlib.import_module(package)
    assert mod.__doc__
    names = getattr(mod, "__all__", [])
    assert len(names) == len(set(names)), "a name is exported twice"
    for name in names:
        obj = getattr(mod, name)
        if inspect.isfunction(obj) or inspect.isclass(obj):
            assert inspect.getdoc(obj), f"{package}.{name} has no docstring"


def test_design_md_public_names_are_exported():
    import lexi_tabular

    for name in [
        "TabularCMDP",
        "evaluate",
        "PolicyValues",
        "concentrability",
        "garnet",
        "from_gymnasium",
        "sample_dataset",
        "OfflineDataset",
        "behaviour_with_concentrability",
        "tabular_iql",
        "lexisafe_tabular",
        "InvalidCMDPError",
        "InvalidDatasetError",
        "InfeasibleError",
        "SolverError",
    ]:
        assert name in lexi_tabular.__all__, name
