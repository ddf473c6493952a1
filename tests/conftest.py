import numpy as np
import pytest


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def netcheck_path():
    """The independent checker shared/tools/netcheck.py (beside the checkout, as in CI), or skip."""
    from pathlib import Path
    here = Path(__file__).resolve()
    for p in (here.parents[2] / "shared" / "tools" / "netcheck.py", Path("/work/shared/tools/netcheck.py")):
        if p.exists():
            return p
    pytest.skip("shared/tools/netcheck.py is not beside the checkout")
