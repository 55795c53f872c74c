"""Fixtures shared by the station tests."""

import pytest


@pytest.fixture()
def doubles(monkeypatch):
    """The pipeline stages of other issues replaced by test_run's deterministic doubles."""
    from test_run import _all_doubles

    from station import stages_pipeline

    for name, fn in _all_doubles().items():
        monkeypatch.setattr(stages_pipeline, name, fn)
