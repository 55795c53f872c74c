"""Recipes: built-ins load; malformed ones are refused naming file, line, field; nothing starts."""

import re
import textwrap

import pytest

from station.cli import main
from station.recipe import DEFAULTS, load_recipe

GOOD = """\
name: t
scan:
  stops: 4
  eyes: all
"""

# (recipe text, field named in the error, line, words the message must hold)
BAD = [
    ("name: t\nscan:\n  stops: 0\n", "scan.stops", 3, "out of range"),
    ("name: t\nscan:\n  stops: four\n", "scan.stops", 3, "expected integer"),
    ("name: t\nscan:\n  stops: 2.5\n", "scan.stops", 3, "expected integer"),
    ("name: t\nscan:\n  stopz: 4\n", "scan", 3, "unknown field 'stopz'"),
    ("name: t\nmasking:\n  method: photoshop\n", "masking.method", 3, "expected one of"),
    ("name: t\ncoverage_threshold: 1.5\n", "coverage_threshold", 2, "out of range"),
    ("name: t\nprimitive: shove\n", "primitive", 2, "expected one of"),
    ("name: t\nmax_leaf_turn_deg: 120\n", "max_leaf_turn_deg", 2, "out of range"),
    ("name: t\nmax_leaf_turn_deg: 0\n", "max_leaf_turn_deg", 2, "out of range"),
    ("name: t\nretries:\n  max_attempts: -1\n", "retries.max_attempts", 3, "out of range"),
    ("name: t\nretries:\n  backoff_s: -0.5\n", "retries.backoff_s", 3, "out of range"),
    ("name: t\nretries:\n  on_fault: panic\n", "retries.on_fault", 3, "expected one of"),
    ("name: t\nleaves:\n  select: ids\n", "leaves.select", 3, "non-empty list of leaf ids"),
    ("name: t\nleaves:\n  select: ids\n  ids: [1, x]\n", "leaves.ids[1]", 4,
     "expected integer"),
    ("name: t\nleaves:\n  ids: [1, 2]\n", "leaves.ids", 3, "select is not 'ids'"),
    ("name: t\nspeed_scale: 0\n", "speed_scale", 2, "out of range"),
    ("name: t\nspeed_scale: 2\n", "speed_scale", 2, "out of range"),
    ("name: t\nseed: -3\n", "seed", 2, "out of range"),
    ("name: t\ninspect: maybe\n", "inspect", 2, "expected boolean"),
    ("name: t\ntimeouts_s:\n  scanning: 0\n", "timeouts_s.scanning", 3, "out of range"),
    ("name: t\nscan:\n  eyes: [zed-lower/left, zed-lower/left]\n", "scan.eyes", 3, "non-unique"),
    ("name: t\nscan:\n  eyes: some\n", "scan.eyes", 3, "expected 'all' or a list of eye"),
    ("scan:\n  stops: 4\n", "(top level)", 1, "missing required field 'name'"),
    ("name: t\nname: u\n", "name", 2, "appears twice"),
    ("name: t\nscan: [stops, 4\n", "", None, "not valid YAML"),
    ("- name: t\n", "", 1, "a recipe is a mapping"),
    ("name: 'has spaces'\n", "name", 1, "does not match"),
    ("name: t\nreconstruction:\n  downscale: 0\n", "reconstruction.downscale", 3,
     "out of range"),
    ("name: t\nscan:\n  eyes: [zed-lower/left, zed-middle/left]\n", "scan.eyes", 3,
     "'zed-middle/left' is not on this station"),
]


def test_builtin_recipes_load_with_defaults_filled_in():
    for name in ("default", "ci"):
        r = load_recipe(name)
        assert r["name"] == name and set(DEFAULTS) <= set(r)
    ci = load_recipe("ci")
    assert ci["scan"]["stops"] < load_recipe("default")["scan"]["stops"]
    assert ci["inspect"] is False


def test_the_recipes_leaf_turn_limit_defaults_to_the_policys():
    from plans.inspection_policy import PolicySettings

    assert DEFAULTS["max_leaf_turn_deg"] == PolicySettings().max_beta_deg
    r = load_recipe(text="name: brittle\nmax_leaf_turn_deg: 30\n")
    assert r["max_leaf_turn_deg"] == 30
    from station.stages_pipeline import policy_settings

    assert policy_settings(r).max_beta_deg == 30  # what the run's inspection plans under


def test_defaults_fill_only_what_is_missing(tmp_path):
    p = tmp_path / "r.yaml"
    p.write_text(GOOD)
    r = load_recipe(p)
    assert r["scan"]["stops"] == 4 and r["scan"]["command_timeout_s"] == 30.0
    assert r["retries"] == DEFAULTS["retries"]


def test_at_least_fifteen_malformed_recipes():
    assert len(BAD) >= 15


@pytest.mark.parametrize("text,field,line,words", BAD, ids=[b[1] or b[3] for b in BAD])
def test_malformed_recipe_refused_by_run_and_nothing_started(tmp_path, capsys, text, field,
                                                             line, words):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    out = tmp_path / "run"
    rc = main(["run", str(p), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("botanybot: error: ")
    where = f"{p}:{line}" if line else f"{p}"
    assert where in err, err
    if field:
        assert f": {field}: " in err, err
    assert words in err, err
    assert not out.exists()  # no run directory: nothing started


@pytest.mark.parametrize("text,field,line,words", BAD[:5], ids=[b[1] for b in BAD[:5]])
def test_validate_command_refuses_the_same(tmp_path, capsys, text, field, line, words):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    assert main(["validate", str(p)]) == 2
    assert f"{p}:{line}: {field}: " in capsys.readouterr().err


def test_validate_command_accepts_the_builtins(capsys):
    assert main(["validate", "ci"]) == 0
    out = capsys.readouterr().out
    assert "ci.yaml: ok" in out and "fits station" in out


def test_unknown_builtin_name_lists_the_known_ones(capsys):
    assert main(["validate", "nosuch"]) == 2
    assert re.search(r"built-in: .*ci.*default", capsys.readouterr().err)


def test_recipe_text_is_resolved_and_dumped_roundtrip(tmp_path):
    from station.recipe import dump_recipe

    r = load_recipe("ci")
    p = tmp_path / "again.yaml"
    p.write_text(dump_recipe(r))
    again = load_recipe(p)
    assert {k: v for k, v in again.items() if k != "_source"} == \
        {k: v for k, v in r.items() if k != "_source"}
    assert textwrap.dedent(dump_recipe(r)).startswith("name: ci")
