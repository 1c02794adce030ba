"""Fixtures shared by the test modules."""

from __future__ import annotations

import pytest
from test_hw_util import start_server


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
