"""Every docstring example in the packages runs and gives what it shows."""

import doctest
import importlib
import pkgutil

import pytest

import data_tools
import fit
import prior

MODULES = ["configs"] + sorted(
    info.name
    for package in (prior, fit, data_tools)
    for info in pkgutil.walk_packages(package.__path__, package.__name__ + ".")
)


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE | doctest.ELLIPSIS)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {name}"
