"""Every module of the package (subpackages included), and every public function and class it
defines, has a docstring."""

import importlib
import inspect
import pkgutil

import pytest

import shoulder_ctrl

MODULES = sorted(m.name for m in pkgutil.walk_packages(shoulder_ctrl.__path__, prefix="shoulder_ctrl."))


def test_subpackages_are_walked():
    assert {"shoulder_ctrl.timing", "shoulder_ctrl.report", "shoulder_ctrl.cli"} <= set(MODULES)


@pytest.mark.parametrize("name", MODULES)
def test_public_api_is_documented(name):
    mod = importlib.import_module(name)
    assert inspect.getdoc(mod), f"module {name} has no docstring"
    missing = [attr for attr, obj in vars(mod).items()
               if not attr.startswith("_") and (inspect.isfunction(obj) or inspect.isclass(obj))
               and obj.__module__ == mod.__name__ and not inspect.getdoc(obj)]
    assert not missing, f"{name}: no docstring on {', '.join(missing)}"
