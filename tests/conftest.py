import numpy as np
import pytest


@pytest.fixture(scope="session", autouse=True)
def private_compile_cache(tmp_path_factory):
    """Tests (and the processes they start) never write to the real ~/.cache/wmrsab."""
    import os

    saved = os.environ.get("WMRSAB_CACHE")
    os.environ["WMRSAB_CACHE"] = str(tmp_path_factory.mktemp("wmrsab-cache"))
    yield
    if saved is None:
        os.environ.pop("WMRSAB_CACHE", None)
    else:
        os.environ["WMRSAB_CACHE"] = saved


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)
