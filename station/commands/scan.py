"""`botanybot scan`: turn the scan turntable and capture every eye at each stop."""

from __future__ import annotations

from pathlib import Path


def register(sub) -> None:
    sc = sub.add_parser("scan", help="turn the scan turntable and capture every eye at each stop")
    sc.add_argument("--station", type=Path, default=None, help="station file (default: simulated)")
    sc.add_argument("--plant", default=None, help="simulated station only: the built-in plant")
    sc.add_argument("--out", type=Path, required=True, help="scan directory (resumed if present)")
    sc.add_argument("--stops", type=int, default=24)
    sc.set_defaults(func=_scan)


def _scan(args) -> int:
    from station.scan import scan
    from station.station_file import open_station

    with open_station(args.station, plant=args.plant, with_arm=False) as st:
        views = scan(st.scan_turntable, st.stereo_cameras, args.out, stops=args.stops)
    print(f"{len(views)} views in {args.out} ({args.stops} stops × "
          f"{sum(len(c.eyes) for c in st.stereo_cameras)} eyes)")
    return 0
