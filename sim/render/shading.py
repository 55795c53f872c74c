"""Lightbox shading, procedural surface patterns and the sensor model, all vectorised.

Surface patterns (fine noise, veins, variegation) are functions of the surface's own ``uv``
(metres), never of world position or of the frame's rng, so a leaf looks the same from every
view and at every turntable angle — which multi-view reconstruction downstream relies on.
Patterns are box-filtered to the pixel footprint so they do not alias into view-dependent
speckle.  Only the sensor noise is drawn from the rng.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from sim import ids
from sim.plants.model import Material

# ----------------------------------------------------------------------------------------
# Light and sensor
# ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Lighting:
    """A lightbox: big overhead softbox, a front fill from the camera side and much ambient.

    Directions point *toward* the light.  With ``albedo = 1`` an upward surface receives about
    1.0; ``background`` is the radiance of rays that hit nothing.  ``shadows`` casts one
    occlusion ray per 2×2 pixel block toward a jittered point of the softbox (soft contact
    shadows under leaves); ids in ``shadow_ignore_ids`` (the glowing box itself) never occlude.
    """

    softbox: float = 0.38
    softbox_dir: tuple[float, float, float] = (0.0, 0.12, 1.0)
    softbox_wrap: float = 0.35  # a large source still lights faces tilted past 90°
    softbox_half_angle: float = np.deg2rad(28.0)  # angular radius, for soft shadows
    fill: float = 0.22
    fill_dir: tuple[float, float, float] = (0.0, -1.0, 0.55)
    ambient: float = 0.48
    background: tuple[float, float, float] = (0.86, 0.86, 0.85)
    specular_exponent: float = 24.0
    shadows: bool = True
    shadow_strength: float = 0.85  # fraction of the softbox term an occluder removes
    shadow_ignore_ids: tuple[int, ...] = (ids.LIGHTBOX,)


@dataclass(frozen=True)
class SensorNoise:
    """Sensor noise on the encoded image (σ² = read_noise² + shot_noise²·y, y ∈ [0, 1]).

    Noise is added after the tone curve, like the residual noise in a camera's processed
    output; ``vignetting`` darkens the corners by that fraction (radial, quadratic); ``blur``
    is the lens's Gaussian point spread σ in pixels (0: the ray caster's hard 1-spp edges).
    """

    read_noise: float = 1.5 / 255
    shot_noise: float = 0.01
    vignetting: float = 0.0
    blur: float = 0.0


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float32)
    return v / np.linalg.norm(v)


def irradiance(n: np.ndarray, view: np.ndarray, L: Lighting,
               softbox_visibility: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Diffuse irradiance (N,) and unit-weight specular lobe (N,) for viewer-facing normals ``n``.

    ``view`` are unit vectors from the surface toward the camera.
    """
    ls, lf = _unit(L.softbox_dir), _unit(L.fill_dir)
    cs = n @ ls
    soft = np.clip((cs + L.softbox_wrap) * (1.0 / (1.0 + L.softbox_wrap)), 0.0, 1.0)
    if softbox_visibility is not None:
        soft *= softbox_visibility
    E = L.ambient + L.softbox * soft + L.fill * np.maximum(n @ lf, 0.0)
    h = view + ls
    h /= np.linalg.norm(h, axis=1, keepdims=True) + 1e-12
    spec = np.maximum(np.einsum("ij,ij->i", n, h), 0.0) ** L.specular_exponent
    spec *= L.softbox * (cs > 0)
    if softbox_visibility is not None:
        spec *= softbox_visibility
    return E.astype(np.float32), spec.astype(np.float32)


@functools.lru_cache(maxsize=1)
def _srgb_lut() -> np.ndarray:
    x = np.linspace(0.0, 1.0, 16384)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055).astype(np.float32)


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """Linear [0, 1] → sRGB-encoded [0, 1] through a 16k-entry table (10× faster than pow)."""
    idx = np.clip(linear, 0.0, 1.0) * 16383.0 + 0.5
    return _srgb_lut()[idx.astype(np.int32)]


def srgb_decode(encoded: np.ndarray) -> np.ndarray:
    """sRGB-encoded [0, 1] → linear."""
    e = np.asarray(encoded, dtype=np.float32)
    return np.where(e <= 0.04045, e / 12.92, ((e + 0.055) / 1.055) ** 2.4).astype(np.float32)


@functools.lru_cache(maxsize=8)
def _vignette(width: int, height: int, cx: float, cy: float, amount: float) -> np.ndarray:
    u, v = np.meshgrid(np.arange(width, dtype=np.float32), np.arange(height, dtype=np.float32))
    r2 = (u - cx) ** 2 + (v - cy) ** 2
    r2max = max((x - cx) ** 2 + (y - cy) ** 2 for x in (0, width - 1) for y in (0, height - 1))
    return (1.0 - amount * r2 / max(r2max, 1.0))[..., None].astype(np.float32)


def expose(linear: np.ndarray, intrinsics, exposure: float, noise: SensorNoise | None,
           rng: np.random.Generator | None) -> np.ndarray:
    """Linear radiance (H, W, 3) → uint8 sRGB image: exposure, vignetting, tone curve, noise."""
    img = linear * np.float32(exposure)
    if noise is not None and noise.blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), float(noise.blur), borderType=cv2.BORDER_REPLICATE)
    if noise is not None and noise.vignetting:
        img *= _vignette(img.shape[1], img.shape[0], float(intrinsics.cx), float(intrinsics.cy),
                         float(noise.vignetting))
    y = srgb_encode(img)
    if noise is not None and (noise.read_noise or noise.shot_noise):
        rng = rng if rng is not None else np.random.default_rng()
        sigma = np.sqrt(np.float32(noise.read_noise) ** 2 + np.float32(noise.shot_noise) ** 2 * y)
        y += sigma * rng.standard_normal(y.shape, dtype=np.float32)
    return np.clip(y * 255.0 + 0.5, 0, 255).astype(np.uint8)


# ----------------------------------------------------------------------------------------
# Procedural patterns
# ----------------------------------------------------------------------------------------

_NT = 512  # noise tile side, texels; features are about 4 texels wide
_TEXELS_PER_FEATURE = 4.0


@functools.lru_cache(maxsize=1)
def _noise_tile() -> tuple[np.ndarray, np.ndarray]:
    """A tileable, band-limited, zero-mean unit-variance noise tile, and its sorted values."""
    rng = np.random.default_rng(20240601)
    f = np.fft.fftfreq(_NT)
    f2 = f[:, None] ** 2 + f[None, :] ** 2
    spec = np.fft.fft2(rng.standard_normal((_NT, _NT))) * np.exp(-f2 * (2 * np.pi * 1.3) ** 2 / 2)
    tile = np.real(np.fft.ifft2(spec))
    tile = ((tile - tile.mean()) / tile.std()).astype(np.float32)
    return tile, np.sort(tile.ravel())


@functools.lru_cache(maxsize=4096)
def _seed_offset(seed: int, salt: int) -> tuple[float, float]:
    h = np.random.default_rng([abs(int(seed)), salt]).uniform(0, _NT, 2)
    return float(h[0]), float(h[1])


def value_noise(uv: np.ndarray, feature: float, seed: int, salt: int = 0) -> np.ndarray:
    """Smooth unit-variance noise (N,) at ``uv`` (metres) with blobs about ``feature`` wide."""
    tile = _noise_tile()[0].ravel()
    ox, oy = _seed_offset(seed, salt)
    s = np.float32(_TEXELS_PER_FEATURE / feature)
    x = uv[:, 0] * s + np.float32(ox)
    y = uv[:, 1] * s + np.float32(oy)
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = x - x0, y - y0
    ix, iy = x0.astype(np.int32) & (_NT - 1), y0.astype(np.int32) & (_NT - 1)
    ix1, iy1 = (ix + 1) & (_NT - 1), (iy + 1) & (_NT - 1)
    r0, r1 = iy * _NT, iy1 * _NT
    a = tile[r0 + ix] + fx * (tile[r0 + ix1] - tile[r0 + ix])
    b = tile[r1 + ix] + fx * (tile[r1 + ix1] - tile[r1 + ix])
    return a + fy * (b - a)


def noise_quantile(q: float) -> float:
    """The value below which a fraction ``q`` of ``value_noise`` lies."""
    s = _noise_tile()[1]
    return float(s[int(np.clip(q, 0.0, 1.0) * (len(s) - 1))])


def hash01(i: np.ndarray, seed: int = 0) -> np.ndarray:
    """A uniform [0, 1) hash of integers (per-triangle jitter where a mesh has no uv)."""
    salt = np.uint64((int(seed) * 0x9E3779B1 + 1) & 0xFFFFFFFFFFFFFFFF)
    x = (np.asarray(i, dtype=np.uint64) + salt) * np.uint64(0xBF58476D1CE4E5B9)
    x ^= x >> np.uint64(31)
    x *= np.uint64(0x94D049BB133111EB)
    x ^= x >> np.uint64(29)
    return ((x >> np.uint64(40)).astype(np.float32)) * np.float32(1.0 / (1 << 24))


def _line_coverage(d: np.ndarray, half_width, footprint: np.ndarray) -> np.ndarray:
    """Fraction of a pixel (box footprint) covered by a line of ``half_width`` at distance d."""
    lo = np.maximum(d - 0.5 * footprint, -half_width)
    hi = np.minimum(d + 0.5 * footprint, half_width)
    return np.clip((hi - lo) / footprint, 0.0, 1.0)


def _fine_noise(uv, footprint, material: Material, salt: int) -> np.ndarray:
    """Two octaves of surface noise (mm scale), attenuated where a pixel spans many blobs."""
    n = np.zeros(len(uv), np.float32)
    for feature, w in ((0.0012, 0.6), (0.004, 0.8)):
        att = np.minimum(np.float32(feature) / footprint, 1.0)
        n += w * att * value_noise(uv, feature, material.pattern_seed, salt + int(feature * 1e4))
    return n


# ----------------------------------------------------------------------------------------
# Shaders: each returns linear albedo (N, 3) float32
# ----------------------------------------------------------------------------------------

_VEIN_SPACING = 0.008  # m between lateral veins along the midrib
_VEIN_COT = 0.85  # lateral veins leave the midrib at about 50°
_VEIN_CURL = 9.0  # 1/m: veins bend toward the tip near the margin


def _c(rgb) -> np.ndarray:
    return np.asarray(rgb, dtype=np.float32).reshape(1, 3)


def shade_leaf(m: Material, uv: np.ndarray, front: np.ndarray, footprint: np.ndarray):
    """Leaf blade: top/back colours, lighter midrib and pinnate veins, variegation, noise."""
    top = _c(m.color)
    back = _c(m.back_color) if m.back_color is not None else np.clip(top * 1.2 + 0.04, 0, 1)
    col = np.where(front[:, None], top, back)
    u, v = uv[:, 0], uv[:, 1]
    if m.variegation > 0:
        var = _c(m.variegation_color) if m.variegation_color is not None else _c((0.72, 0.7, 0.32))
        th = noise_quantile(1.0 - m.variegation)
        low = (value_noise(uv, 0.012, m.pattern_seed, 7)
               + 0.35 * value_noise(uv, 0.004, m.pattern_seed, 8)) * np.float32(1 / 1.06)
        mix = np.clip((low - th) * 2.5 + 0.5, 0.0, 1.0)[:, None]
        col = col + mix * (var - col)
    vein = _c(m.vein_color) if m.vein_color is not None else None
    av = np.abs(v)
    # midrib, tapering from base to tip
    w_mid = np.float32(0.0002) + np.float32(0.0008) * np.exp(-np.maximum(u, 0) / 0.08)
    cov = _line_coverage(av, w_mid, footprint)
    # lateral veins: lines of constant u - cot·|v| - curl·v², alternating between the sides
    sp = np.float32(_VEIN_SPACING)
    s = u - _VEIN_COT * av - _VEIN_CURL * v * v + (v < 0) * (0.5 * sp)
    ds = (s / sp - np.floor(s / sp + 0.5)) * sp / np.float32(np.sqrt(1 + _VEIN_COT**2))
    w_lat = np.float32(0.00035) * np.clip(1.0 - av / 0.05, 0.25, 1.0)
    lat = 0.6 * _line_coverage(np.abs(ds), w_lat, footprint) * (av > w_mid) * (u > 0)
    cov = np.maximum(cov, lat)[:, None]
    target = vein if vein is not None else np.clip(col * 1.3 + 0.05, 0, 1)
    col = col + cov * (target - col)
    n = _fine_noise(uv, footprint, m, 1)
    return col * (1.0 + np.float32(m.noise) * n)[:, None]


def shade_plain(m: Material, uv: np.ndarray | None, tri: np.ndarray, footprint: np.ndarray):
    """One colour with fine surface noise (per-triangle jitter where there is no uv)."""
    col = np.broadcast_to(_c(m.color), (len(tri), 3))
    if not m.noise:
        return col.astype(np.float32)
    if uv is not None:
        n = _fine_noise(uv, footprint, m, 2)
    else:
        n = (hash01(tri, m.pattern_seed) - 0.5) * np.float32(3.46)
    return col * (1.0 + np.float32(m.noise) * n)[:, None]


class TextureSampler:
    """Bilinear lookup of a (linearised) texture with a mip level chosen per frame.

    ``uv`` ∈ [0, 1]²: u along image columns (left → right), v along rows (top → bottom).
    Texels are looked up at the level whose texel best matches the pixel footprint, so edges
    render sharp but not aliased; sRGB texels are linearised before averaging.
    """

    def __init__(self, texture: np.ndarray, color=(1.0, 1.0, 1.0), black: float = 0.03):
        t = np.asarray(texture)
        if t.dtype != np.uint8 or t.ndim not in (2, 3):
            raise ValueError("texture must be an H×W or H×W×3 uint8 image")
        if t.ndim == 2:
            t = np.repeat(t[..., None], 3, axis=2)
        lin = srgb_decode(t[..., :3].astype(np.float32) / 255.0)
        lin = black + (_c(color).reshape(1, 1, 3) - black) * lin
        self.levels = [lin.astype(np.float32)]
        while min(self.levels[-1].shape[:2]) > 8:
            a = self.levels[-1]
            self.levels.append(cv2.resize(a, (a.shape[1] // 2, a.shape[0] // 2),
                                          interpolation=cv2.INTER_AREA))

    def sample(self, uv: np.ndarray, texels_per_metre_uv: np.ndarray,
               footprint: np.ndarray) -> np.ndarray:
        """Albedo (N, 3); ``texels_per_metre_uv`` is uv units per metre of surface (N,)."""
        w0 = self.levels[0].shape[1]
        per_px = np.median(footprint * texels_per_metre_uv) * w0 if len(uv) else 1.0
        lvl = int(np.clip(np.floor(np.log2(max(per_px, 1e-6))), 0, len(self.levels) - 1))
        tex = self.levels[lvl]
        h, w = tex.shape[:2]
        x = np.clip(uv[:, 0] * w - 0.5, 0, w - 1.001)
        y = np.clip(uv[:, 1] * h - 0.5, 0, h - 1.001)
        x0, y0 = x.astype(np.int32), y.astype(np.int32)
        fx, fy = (x - x0)[:, None], (y - y0)[:, None]
        a = tex[y0, x0] + fx * (tex[y0, x0 + 1] - tex[y0, x0])
        b = tex[y0 + 1, x0] + fx * (tex[y0 + 1, x0 + 1] - tex[y0 + 1, x0])
        return a + fy * (b - a)
