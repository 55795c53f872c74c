"""``analyze``: a cloud file in, a twin directory out (the call the state machine makes)."""

from __future__ import annotations

from pathlib import Path

from reconstruction.twin.assemble import build_twin
from reconstruction.twin.loading import Cloud, load_input
from reconstruction.twin.model import Twin
from reconstruction.twin.store import write_twin
from reconstruction.twin.table import format_table


def analyze(input_path: str | Path, out_dir: str | Path | None, units: str = "m",
            up: str = "z", detector: str = "ours", measure: str = "surface",
            splat_surface: bool = True) -> Twin:
    """Segment, detect and measure the plant in ``input_path`` (a point-cloud PLY, a 3DGS
    ``splats.ply`` or ``.xyz``/``.txt``); write the twin to ``out_dir`` unless it is None.
    A splat model is analysed through the surface it renders (``splat_surface``; False: its
    centres).  Bad input raises ValueError / FileNotFoundError naming the cause."""
    cloud = load_input(input_path, units, up, splat_surface)
    return analyze_cloud(cloud, input_path, out_dir, units, up, detector, measure)


def analyze_cloud(cloud: Cloud, input_path: str | Path, out_dir: str | Path | None,
                  units: str = "m", up: str = "z", detector: str = "ours",
                  measure: str = "surface") -> Twin:
    """:func:`analyze` on a cloud already loaded (``loading.load_input``): the splat surface
    is rendered once when several detectors or measures run on one model."""
    twin = build_twin(cloud, detector=detector, measure=measure)
    twin.input_path, twin.units, twin.up = str(input_path), units, up
    if out_dir is not None:
        write_twin(twin, out_dir, str(input_path), units, up,
                   table=format_table(twin, Path(input_path).stem))
    return twin
