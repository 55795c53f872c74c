"""`botanybot reconstruct --time-limit`: 0 means no limit (as in the benchmark), not 0 s."""

import math

import pytest

from station.cli import main
from station.commands.reconstruct import time_limit


def test_zero_time_limit_means_no_limit():
    assert time_limit(None) is None
    assert time_limit(0) is None
    assert time_limit(0.0) is None
    assert time_limit(480) == 480.0


@pytest.mark.parametrize("bad", [-1.0, math.nan])
def test_negative_or_nan_time_limit_is_refused(bad):
    with pytest.raises(ValueError, match="--time-limit"):
        time_limit(bad)


def test_cli_names_the_bad_time_limit(tmp_path, capsys):
    rc = main(["reconstruct", str(tmp_path), "--out", str(tmp_path / "o"), "--time-limit", "-5"])
    assert rc == 2
    assert "--time-limit" in capsys.readouterr().err
