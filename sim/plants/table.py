"""The paper's Table I (leaf height and area, mean ± std) computed from plants' ground truth,
for ``botanybot sim plants`` and for checking presets against the paper."""

from __future__ import annotations

import numpy as np

from sim.plants.model import Plant

_COLUMNS = [("name", "plant", "s"), ("species", "species", "s"), ("leaves", "leaves", "d"),
            ("height_mean_cm", "height cm", ".1f"), ("height_std_cm", "± std", ".1f"),
            ("area_mean_cm2", "area cm²", ".1f"), ("area_std_cm2", "± std", ".1f")]


def plant_summary_rows(plants: list[Plant]) -> list[dict]:
    """One row per plant: leaf count and leaf-centroid height / blade area mean and std
    (population std, as numpy computes it)."""
    rows = []
    for p in plants:
        h = np.array([lf.height for lf in p.leaves]) * 100.0
        a = np.array([lf.area for lf in p.leaves]) * 1e4
        rows.append(dict(name=p.name, species=p.species, leaves=len(p.leaves),
                         height_mean_cm=float(h.mean()) if len(h) else float("nan"),
                         height_std_cm=float(h.std()) if len(h) else float("nan"),
                         area_mean_cm2=float(a.mean()) if len(a) else float("nan"),
                         area_std_cm2=float(a.std()) if len(a) else float("nan")))
    return rows


def format_plant_table(rows: list[dict]) -> str:
    """``rows`` as an aligned text table: text left, numbers right."""
    cells = [[f"{row[k]:{fmt}}" for k, _, fmt in _COLUMNS] for row in rows]
    heads = [h for _, h, _ in _COLUMNS]
    widths = [max([len(h)] + [len(c[j]) for c in cells]) for j, h in enumerate(heads)]
    left = [fmt == "s" for _, _, fmt in _COLUMNS]

    def line(vals):
        return "  ".join(v.ljust(w) if lf else v.rjust(w)
                         for v, w, lf in zip(vals, widths, left, strict=True)).rstrip()

    out = [line(heads), line(["-" * w for w in widths])]
    out += [line(c) for c in cells]
    return "\n".join(out)
