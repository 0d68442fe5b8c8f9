"""Session-scoped scenes for the MJX tests (helpers live in ``sim_testing``)."""

import pytest
from sim_testing import load_cached


@pytest.fixture(scope="session")
def scene_loader():
    """``name -> (spec, mj_model, mjx_model)``, each loaded once per session."""
    return load_cached
