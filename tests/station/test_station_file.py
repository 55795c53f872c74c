"""Station files: validated, with errors naming file, line and field."""

import pytest

from drivers.config_files import config_path
from drivers.interfaces import Device
from station.station_file import load_station_file, open_station
from station.yaml_source import ConfigError

GOOD = config_path("station.sim.yaml").read_text()


def _write(tmp_path, text):
    p = tmp_path / "station.yaml"
    p.write_text(text)
    return p


def test_default_station_is_valid_and_all_sim():
    doc = load_station_file()
    assert doc.data["scan"]["turntable"]["driver"] == "sim"


@pytest.mark.parametrize(
    "old, new, field, expect",
    [
        (
            "driver: sim\n    position",
            "driver: simm\n    position",
            "scan.turntable.driver",
            "one of",
        ),
        ("max_speed: 1.0  ", "max_speed: -1.0 ", "scan.turntable.max_speed", "out of range"),
        (
            "resolution: [640, 360]       # per eye, width × height",
            "resolution: [640]",
            "resolution",
            "minItems",
        ),
        ("baseline: 0.120              # m", "baseline: wide", "baseline", "expected number"),
        ("  exposure: 0.010", "  exposur: 0.010", "scan", "unknown field 'exposur'"),
    ],
)
def test_bad_fields_name_file_line_and_field(tmp_path, old, new, field, expect):
    assert old in GOOD
    p = _write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(ConfigError) as e:
        load_station_file(p)
    msg = str(e.value)
    assert str(p) in msg and field in msg and expect in msg
    assert e.value.line is not None
    assert new.split(":")[0].strip() in p.read_text().splitlines()[
        e.value.line - 1
    ] or e.value.field.startswith("scan")


def test_broken_yaml_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match=r"station.yaml:\d+: .*not valid YAML"):
        load_station_file(_write(tmp_path, "scan: [1,\n"))
    with pytest.raises(ConfigError, match="file not found"):
        load_station_file(tmp_path / "nope.yaml")


def test_real_driver_not_built_yet_is_a_clear_error(tmp_path):
    text = GOOD.replace(
        "driver: sim\n    position: [0.0, 0.0, 0.0]",
        "driver: modbus\n    position: [0.0, 0.0, 0.0]",
        1,
    )
    with pytest.raises(ConfigError, match="'modbus'.*not built yet"):
        open_station(_write(tmp_path, text))


def test_open_station_gives_only_devices():
    st = open_station(plant="croton", with_arm=False)
    assert all(isinstance(d, Device) for d in st.all())
    assert not hasattr(st, "world")
