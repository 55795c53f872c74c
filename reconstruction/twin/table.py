"""The per-plant table in the layout of the paper's Table I (leaf height and area, mean ±
std, number of leaves), plus one line per leaf."""

from __future__ import annotations

import numpy as np

from reconstruction.twin.model import Twin


def table_row(twin: Twin, name: str) -> dict:
    lv = twin.leaves()
    h = np.array([c.shape.height for c in lv]) * 100
    a = np.array([c.shape.area for c in lv]) * 1e4
    nan = float("nan")
    return dict(plant=name, leaves=len(lv),
                height_mean_cm=float(h.mean()) if len(h) else nan,
                height_std_cm=float(h.std()) if len(h) else nan,
                area_mean_cm2=float(np.nanmean(a)) if len(a) else nan,
                area_std_cm2=float(np.nanstd(a)) if len(a) else nan)


def format_table(twin: Twin, name: str) -> str:
    r = table_row(twin, name)
    lines = ["Plant            Leaf height (cm)   Leaf area (cm²)   Num. leaves",
             f"{name:<16} {r['height_mean_cm']:6.1f} ± {r['height_std_cm']:<5.1f}"
             f"      {r['area_mean_cm2']:6.1f} ± {r['area_std_cm2']:<5.1f}   {r['leaves']:>5d}",
             "", "id  class        height cm  length cm  width cm  area cm²  points"]
    for c in twin.leaves():
        s = c.shape
        lines.append(f"{c.id:<3d} {c.cls:<12} {s.height * 100:9.1f}  {s.length * 100:9.1f}"
                     f"  {s.width * 100:8.1f}  {s.area * 1e4:8.1f}  {c.n_points:6d}")
    if twin.notes:
        lines += ["", *("note: " + n for n in twin.notes)]
    return "\n".join(lines)
