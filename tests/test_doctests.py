"""The Examples sections of the docstrings run (as freud's tests/test_doctests.py does)."""
import doctest
import importlib

import pytest

MODULES = ["nullstress.network", "nullstress.meanfield", "nullstress.stats"]


@pytest.mark.parametrize("name", MODULES)
def test_doctests(name):
    mod = importlib.import_module(name)
    res = doctest.testmod(mod, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert res.attempted > 0, f"{name} has no examples"
    assert res.failed == 0
