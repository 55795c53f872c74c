"""`botanybot validate RECIPE`: check a recipe (and, with --station, its fit to a station)."""

from __future__ import annotations

from pathlib import Path


def register(sub) -> None:
    v = sub.add_parser("validate", help="check a recipe file against its schema; start nothing")
    v.add_argument("recipe", help="recipe file, or a built-in name (default, ci)")
    v.add_argument("--station", type=Path, default=None,
                   help="also check the recipe against this station file (default: simulated)")
    v.set_defaults(func=_validate)


def _validate(args) -> int:
    from station.recipe import check_against_station, load_recipe, summary
    from station.station_file import eye_names, load_station_file

    recipe = load_recipe(args.recipe)
    station = load_station_file(args.station)
    check_against_station(recipe, eye_names(station.data))
    print(f"{recipe['_source']}: ok — {summary(recipe)}")
    print(f"fits station {station.path} ({station.data['name']})")
    return 0
