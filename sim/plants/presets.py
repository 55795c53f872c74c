"""The eight plants of the paper as generator presets.

Leaf counts are the true counts of the paper's Table II (the denominators); leaf-height and
leaf-area means and standard deviations are its Table I.  Heights are leaf-centroid heights
above the pot bottom.  ``tiny`` leaves (about 1 cm long) sit where the paper's segmentation
lost leaves: at branch points and next to the soil.  Colours are written as sRGB bytes (what
one reads off a photograph) and stored linear, as the renderer wants.
"""

from __future__ import annotations

from dataclasses import dataclass

from sim.plants.model import PotSpec

CM = 0.01
CM2 = 1e-4


def linear(r: int, g: int, b: int) -> tuple[float, float, float]:
    """sRGB bytes → linear RGB in [0, 1]."""

    def f(c):
        c = c / 255.0
        return c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4

    return (round(f(r), 4), round(f(g), 4), round(f(b), 4))


TERRACOTTA = linear(186, 98, 62)
DARK_PLASTIC = linear(38, 38, 40)
SOIL = linear(72, 52, 38)


@dataclass(frozen=True)
class PresetSpec:
    """Everything that makes one preset's plants look like the paper's plant."""

    name: str
    species: str
    n_leaves: int
    height_mean: float  # m, leaf centroid above the pot bottom (Table I)
    height_std: float
    area_mean: float  # m² (Table I)
    area_std: float
    habit: str  # "stem": leaves along stem(s); "rosette": long petioles from a basal crown
    shapes: tuple[tuple[str, float, float, float], ...]  # (shape, weight, aspect lo, hi)
    pot: PotSpec
    pot_color: tuple[float, float, float]
    pot_specular: float
    stem_color: tuple[float, float, float]
    stem_radius: tuple[float, float]  # m at the base, at the top
    pitch: tuple[float, float]  # deg, elevation of the midrib where it leaves the petiole
    droop: tuple[float, float]  # rad, total turn of the midrib toward the tip (down = +)
    curl: tuple[float, float]  # rad, cupping at the widest half-width (edges up = +)
    petiole_radius: float
    petiole_frac: tuple[float, float] = (0.1, 0.2)  # stem habit: length / blade length
    petiole_rise: tuple[float, float] = (55.0, 80.0)  # rosette: deg elevation of the chord
    petiole_range: tuple[float, float] = (0.02, 0.40)  # rosette: m, solved for the height
    crown: tuple[float, float] = (0.0, 0.02)  # rosette: m above the soil leaves arise
    side_stems: int = 0
    branch_height: tuple[float, float] = (0.15, 0.2)  # m above the pot bottom
    side_angle: tuple[float, float] = (30.0, 45.0)  # deg from vertical where a branch leaves
    leaf_top: tuple[float, float, float] = linear(60, 115, 40)
    leaf_back: tuple[float, float, float] = linear(115, 160, 85)
    vein: tuple[float, float, float] | None = None
    variegation_color: tuple[float, float, float] | None = None
    variegation: float = 0.0
    leaf_specular: float = 0.08
    break_angle: float = 70.0  # deg
    stiffness: float = 0.02  # N·m/rad for a 30 cm² leaf; scales with area^0.75
    tiny: int = 0
    tiny_area: tuple[float, float] = (0.15 * CM2, 0.45 * CM2)  # ≈ 1 cm long
    default_seed: int = 0


def _pot(height, r_top, r_bottom, soil_depth=0.015) -> PotSpec:
    return PotSpec(radius_bottom=r_bottom, radius_top=r_top, height=height,
                   soil_depth=soil_depth)


_PEPPER = dict(
    species="Capsicum annuum", habit="stem",
    shapes=(("ovate", 0.6, 0.38, 0.5), ("lanceolate", 0.4, 0.3, 0.4)),
    pot=_pot(0.12, 0.075, 0.055), pot_color=TERRACOTTA, pot_specular=0.03,
    stem_color=linear(88, 128, 58), stem_radius=(0.0045, 0.0022),
    pitch=(-10.0, 40.0), droop=(0.1, 0.6), curl=(-0.1, 0.35), petiole_radius=0.0012,
    petiole_frac=(0.15, 0.3), side_angle=(30.0, 45.0),
    leaf_top=linear(56, 108, 34), leaf_back=linear(112, 158, 82), vein=linear(120, 168, 92),
    break_angle=65.0, stiffness=0.012,
)

PRESETS: dict[str, PresetSpec] = {
    "pepper-1": PresetSpec(name="pepper-1", n_leaves=23, height_mean=25.4 * CM,
                           height_std=6.4 * CM, area_mean=18.4 * CM2, area_std=15.3 * CM2,
                           side_stems=3, branch_height=(0.15, 0.21), tiny=1, default_seed=101,
                           **_PEPPER),
    "pepper-2": PresetSpec(name="pepper-2", n_leaves=17, height_mean=25.8 * CM,
                           height_std=5.7 * CM, area_mean=16.1 * CM2, area_std=7.8 * CM2,
                           side_stems=2, branch_height=(0.16, 0.22), tiny=3, default_seed=102,
                           **_PEPPER),
    "pepper-3": PresetSpec(name="pepper-3", n_leaves=22, height_mean=31.5 * CM,
                           height_std=4.5 * CM, area_mean=11.2 * CM2, area_std=8.5 * CM2,
                           side_stems=3, branch_height=(0.2, 0.27), tiny=1, default_seed=103,
                           **_PEPPER),
    "pp-philodendron": PresetSpec(
        name="pp-philodendron", species="Philodendron erubescens 'Pink Princess'",
        n_leaves=7, height_mean=23.3 * CM, height_std=3.2 * CM, area_mean=46.1 * CM2,
        area_std=13.5 * CM2, habit="rosette", shapes=(("cordate", 1.0, 0.55, 0.7),),
        pot=_pot(0.11, 0.065, 0.05), pot_color=DARK_PLASTIC, pot_specular=0.15,
        stem_color=linear(78, 92, 52), stem_radius=(0.006, 0.005), pitch=(-45.0, -5.0),
        droop=(0.05, 0.35), curl=(-0.15, 0.25), petiole_radius=0.0025,
        petiole_rise=(50.0, 75.0), petiole_range=(0.03, 0.25), crown=(0.0, 0.06),
        leaf_top=linear(34, 52, 30), leaf_back=linear(92, 62, 70),
        variegation_color=linear(236, 142, 172), variegation=0.3, leaf_specular=0.12,
        break_angle=75.0, stiffness=0.03, default_seed=104),
    "alocasia": PresetSpec(
        name="alocasia", species="Alocasia × amazonica", n_leaves=6, height_mean=30.8 * CM,
        height_std=6.9 * CM, area_mean=55.8 * CM2, area_std=35.5 * CM2, habit="rosette",
        shapes=(("sagittate", 1.0, 0.5, 0.62),), pot=_pot(0.13, 0.075, 0.055),
        pot_color=DARK_PLASTIC, pot_specular=0.15, stem_color=linear(96, 112, 70),
        stem_radius=(0.011, 0.01), pitch=(-35.0, -5.0), droop=(0.05, 0.3), curl=(-0.2, 0.15),
        petiole_radius=0.004, petiole_rise=(65.0, 82.0), petiole_range=(0.03, 0.42),
        crown=(0.0, 0.02), leaf_top=linear(24, 58, 38), leaf_back=linear(108, 72, 92),
        vein=linear(220, 230, 210), leaf_specular=0.18, break_angle=70.0, stiffness=0.04,
        default_seed=105),
    "anthurium": PresetSpec(
        name="anthurium", species="Anthurium andraeanum", n_leaves=12, height_mean=27.3 * CM,
        height_std=6.8 * CM, area_mean=38.2 * CM2, area_std=12.2 * CM2, habit="rosette",
        shapes=(("cordate", 1.0, 0.5, 0.65),), pot=_pot(0.12, 0.07, 0.052),
        pot_color=TERRACOTTA, pot_specular=0.03, stem_color=linear(84, 110, 56),
        stem_radius=(0.006, 0.005), pitch=(-50.0, -10.0), droop=(0.05, 0.35),
        curl=(-0.1, 0.25), petiole_radius=0.002, petiole_rise=(55.0, 80.0),
        petiole_range=(0.02, 0.35), crown=(0.0, 0.05), leaf_top=linear(30, 88, 34),
        leaf_back=linear(92, 140, 72), leaf_specular=0.25, break_angle=80.0, stiffness=0.035,
        tiny=1, tiny_area=(0.4 * CM2, 1.0 * CM2), default_seed=106),
    "chroma-belize": PresetSpec(
        name="chroma-belize", species="Cordyline fruticosa 'Chroma Belize'", n_leaves=13,
        height_mean=20.7 * CM, height_std=5.0 * CM, area_mean=40.1 * CM2, area_std=21.7 * CM2,
        habit="stem", shapes=(("lanceolate", 0.6, 0.22, 0.32), ("elliptic", 0.4, 0.3, 0.4)),
        pot=_pot(0.10, 0.065, 0.05, 0.012), pot_color=DARK_PLASTIC, pot_specular=0.15,
        stem_color=linear(92, 70, 60), stem_radius=(0.006, 0.004), pitch=(-20.0, 55.0),
        droop=(0.1, 0.6), curl=(0.0, 0.3), petiole_radius=0.0025, petiole_frac=(0.05, 0.12),
        leaf_top=linear(62, 98, 44), leaf_back=linear(120, 80, 90),
        variegation_color=linear(200, 52, 92), variegation=0.35, break_angle=60.0,
        stiffness=0.025, tiny=2, tiny_area=(0.2 * CM2, 0.6 * CM2), default_seed=107),
    "croton": PresetSpec(
        name="croton", species="Codiaeum variegatum", n_leaves=9, height_mean=19.7 * CM,
        height_std=4.4 * CM, area_mean=27.8 * CM2, area_std=10.5 * CM2, habit="stem",
        shapes=(("elliptic", 0.6, 0.35, 0.45), ("lanceolate", 0.4, 0.22, 0.3)),
        pot=_pot(0.10, 0.062, 0.048, 0.012), pot_color=TERRACOTTA, pot_specular=0.03,
        stem_color=linear(112, 86, 60), stem_radius=(0.005, 0.003), pitch=(-15.0, 35.0),
        droop=(0.1, 0.5), curl=(0.0, 0.3), petiole_radius=0.0018, petiole_frac=(0.12, 0.25),
        leaf_top=linear(40, 84, 34), leaf_back=linear(122, 130, 62), vein=linear(232, 200, 40),
        variegation_color=linear(204, 62, 30), variegation=0.4, leaf_specular=0.2,
        break_angle=40.0, stiffness=0.05, default_seed=108),
}


def preset_names() -> list[str]:
    return list(PRESETS)


def get_preset(name: str) -> PresetSpec:
    """The preset called ``name``; a ValueError names it and lists the valid ones."""
    try:
        return PRESETS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown plant preset {name!r}; valid presets: "
                         f"{', '.join(PRESETS)}") from None
