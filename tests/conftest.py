"""Fixtures shared by the test modules."""

from __future__ import annotations

import pytest
from test_hw_util import start_server


def pytest_collection_modifyitems(config, items) -> None:
    """Each test that uses a module-scoped fixture joins its module's xdist group (the
    ``--dist loadgroup`` of pyproject.toml): one worker runs those tests, so the fixture is
    made once, not once per worker; the other tests are spread one by one."""
    for item in items:
        info = getattr(item, "_fixtureinfo", None)
        defs = info.name2fixturedefs.values() if info is not None else ()
        if any(d and d[-1].scope == "module" for d in defs):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))


@pytest.fixture(scope="session")
def paper_model_file(tmp_path_factory):
    """A model file of hydraulic-paper (``model_util.paper_model``); its path as a string."""
    from model_util import paper_model

    return str(paper_model(tmp_path_factory.mktemp("paper_model")))


@pytest.fixture(scope="module")
def server():
    """A ``jointlab serve-sim`` of hydraulic-paper for one test module; yields its port."""
    proc, port = start_server()
    yield port
    proc.kill()
    proc.wait()
