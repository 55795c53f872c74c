"""A surface cloud from a 3DGS model: why — Gaussian centres are not the surface.

A trained splat model keeps opaque Gaussians inside the pot and behind blades (nothing in the
photometric loss pushes them out) and spreads its centres a few millimetres around the true
surface, unevenly dense.  What the model *shows* is the surface: so we render it from virtual
cameras around the plant, take each pixel's median depth (where the transmittance falls
below ½, robust to faint floaters behind and in front; the depth at which the ray meets that
Gaussian, see :func:`ray_depths`) where the accumulated alpha exceeds ½, back-project those
pixels and thin them on a voxel grid to an even density like a scan.
Gaussians hidden inside the pot or a stem are never the first surface a ray meets, so they
drop out.  The cameras come from the model alone (its opaque centres' extent), so this works
on any ``splats.ply``; they sit on rings of elevations like the scan's eyes (a few degrees
above the pot's base to well above the plant) plus one view from straight above.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

OPAQUE = 0.5  # opacity above which a Gaussian's centre counts for the model's extent
ALPHA_MIN = 0.5  # a pixel is surface where the accumulated alpha exceeds this
ELEVATIONS_DEG = (10.0, 35.0, 60.0)
AZIMUTHS = 8
DISTANCE = 2.0  # camera distance in bounding-sphere radii (little perspective stretch)
PIXEL_M = 0.0015  # pixel footprint at the plant's centre (m): ~ the output voxel
MAX_PX = 768  # square virtual images at most this big
VOXEL = 0.001  # m: output density ≈ one point per mm² of surface (as the sampled clouds)
MIN_VIEWS = 2  # a voxel seen in fewer views is a speck of one view (an edge or a floater)
CONSISTENT = 0.003  # m: views agree on a surface when they put it in the same voxel this big
MLS_STEPS = 2  # projections of blade points on their local plane
MLS_VOXEL = 0.002  # m: planes fitted on this coarser grid (speed; the ball holds ~30 cells)
MLS_RADIUS = 0.006  # m: wider than the two faces' gap, narrower than a blade
MLS_FLAT, MLS_WIDE = 0.5, 0.1  # a sheet: λ3 < 0.5 λ2 and λ2 > 0.1 λ1 (a stem is a line)
LABEL_RADIUS = 0.003  # m: a Gaussian farther than this from the surface gets label −1


@dataclass
class SplatSurface:
    """Surface points (n, 3) and colours (n, 3) in the splats' frame and units; the Gaussian
    centres (N, 3) in the same frame, and how many views saw each point."""

    points: np.ndarray
    colors: np.ndarray
    centres: np.ndarray
    views: np.ndarray
    n_views: int


def _look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """World-to-camera 4×4 (OpenCV axes: z forward, y down) for a camera at ``eye``."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)  # image y points against ``up``
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ eye
    return T


def virtual_cameras(lo: np.ndarray, hi: np.ndarray, R_zup_input: np.ndarray,
                    elevations=None, azimuths: int | None = None,
                    size: int | None = None) -> tuple[list[np.ndarray], np.ndarray]:
    """Viewmats (world = the input frame) on rings around the box ``lo``–``hi`` (z-up
    coordinates, rows of ``R_zup_input`` are the z-up axes in input coordinates) and one from
    above; one shared intrinsic matrix (square images, ``size`` px or sized to PIXEL_M).  The
    box's bounding sphere fills the image."""
    elevations = ELEVATIONS_DEG if elevations is None else elevations
    azimuths = AZIMUTHS if azimuths is None else azimuths
    centre = 0.5 * (lo + hi)
    radius = 0.5 * float(np.linalg.norm(hi - lo)) + 0.01
    dist = DISTANCE * radius
    f = dist / PIXEL_M  # the footprint at the plant's centre
    size = size or int(np.clip(2 * f * np.tan(np.arcsin(1.0 / DISTANCE)), 128, MAX_PX))
    f = 0.5 * size / np.tan(np.arcsin(1.0 / DISTANCE))  # the bounding sphere fills the frame
    K = np.array([[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1.0]])
    up = np.array([0.0, 0.0, 1.0])
    eyes = []
    for k, el in enumerate(np.radians(elevations)):
        for a in np.arange(azimuths) * 2 * np.pi / azimuths + k * np.pi / azimuths:
            eyes.append(centre + dist * np.array([np.cos(a) * np.cos(el),
                                                  np.sin(a) * np.cos(el), np.sin(el)]))
    eyes.append(centre + dist * up)
    R_in = R_zup_input.T  # z-up coordinates → input coordinates
    mats = []
    for e in eyes:
        T_zup = _look_at(e, centre, up if abs((centre - e)[2]) < 0.99 * dist else
                         np.array([0.0, 1.0, 0.0]))
        T = T_zup.copy()
        T[:3, :3] = T_zup[:3, :3] @ R_in.T  # p_zup = R_in.T @ p_in
        mats.append(T)
    return mats, K


def fit_settings(path: str | Path) -> tuple[float, bool]:
    """(eps2d, antialiased): the screen-space blur the model at ``path`` was fitted with, from
    the ``metrics.json`` that ``botanybot reconstruct`` writes beside it (its ``config``; no
    ``rasterize_mode`` there: classic, the trainer's mode before it had one); without that
    file, the trainer's defaults.  Why: a model fitted sharp (eps2d 0.1, antialiased) renders
    fattened silhouettes and thin parts at 0.3 classic, and one fitted at 0.3 classic loses its
    thin parts rendered sharp.  Measured (twin bench, eight presets, mean of five voxel-grid
    offsets): models fitted at 0.1 antialiased (96 views, 640×360) rendered at 0.3 classic:
    area error 12.7 %, width 0.51 cm, 85.8 of 109 leaves detected; as fitted: 8.0 %, 0.33 cm,
    87.4; models fitted at 0.3 classic rendered at 0.1 antialiased: detected 85.0 → 77.4,
    length 1.06 → 1.34 cm."""
    from reconstruction.splats.render import DEFAULT_EPS2D, DEFAULT_RASTERIZE_MODE
    from reconstruction.splats.train import metrics_beside

    doc = metrics_beside(path)
    if doc is None:
        return float(DEFAULT_EPS2D), DEFAULT_RASTERIZE_MODE == "antialiased"
    m = Path(path).parent / "metrics.json"
    try:
        cfg = doc.get("config", {})
        eps2d = float(cfg.get("eps2d", DEFAULT_EPS2D))
    except (ValueError, AttributeError, TypeError) as e:
        raise ValueError(f"{m}: not a reconstruction metrics file ({e})") from None
    mode = cfg.get("rasterize_mode") or "classic"
    if mode not in ("classic", "antialiased") or not np.isfinite(eps2d) or eps2d < 0:
        raise ValueError(f"{m}: unknown render settings eps2d={eps2d!r}, "
                         f"rasterize_mode={mode!r}")
    return eps2d, mode == "antialiased"


def render_surface(model, viewmat: np.ndarray, K: np.ndarray, width: int, height: int,
                   eps2d: float = 0.3, antialiased: bool = False):
    """(colour (H,W,3) un-premultiplied, alpha (H,W), median depth (H,W), NaN where no
    surface) of ``model`` (a :class:`reconstruction.splats.model.Splats`) in one camera,
    blurred by ``eps2d`` px² (``antialiased``: opacity-compensated), as it was fitted."""
    import torch

    from reconstruction.splats.project import ALPHA_MAX, project
    from reconstruction.splats.raster_cpu import pixel_pairs
    from reconstruction.splats.sh import eval_sh

    with torch.no_grad():
        vm = torch.as_tensor(viewmat, dtype=torch.float32)
        Kt = torch.as_tensor(K, dtype=torch.float32)
        pr = project(model.means, model.quats, model.scales, model.opacities, vm, Kt, width,
                     height, eps2d=eps2d, antialiased=antialiased)
        order = torch.argsort(pr.depths, stable=True)
        pr = type(pr)(*(getattr(pr, f)[order] for f in ("ids", "means2d", "conics", "depths",
                                                         "opacities", "extents", "radii")))
        n_pix = width * height
        rgb = np.zeros((n_pix, 3))
        acc = np.zeros(n_pix)
        depth = np.full(n_pix, np.nan)
        if len(pr.ids) == 0:
            return rgb.reshape(height, width, 3), acc.reshape(height, width), \
                depth.reshape(height, width)
        gid, pix = pixel_pairs(pr, width, height)
        if len(gid) == 0:
            return rgb.reshape(height, width, 3), acc.reshape(height, width), \
                depth.reshape(height, width)
        cam = -vm[:3, :3].T @ vm[:3, 3]
        means = model.means[pr.ids]
        dirs = means - cam
        dirs = dirs / dirs.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        col = eval_sh(model.sh_degree, model.coeffs()[pr.ids], dirs).clamp(0, 1)
        m2 = pr.means2d[gid]
        cn = pr.conics[gid]
        dx = (pix % width).float() - m2[:, 0]
        dy = torch.div(pix, width, rounding_mode="floor").float() - m2[:, 1]
        q = cn[:, 0] * dx * dx + 2 * cn[:, 1] * dx * dy + cn[:, 2] * dy * dy
        alpha = (pr.opacities[gid] * torch.exp(-0.5 * q)).clamp_max(ALPHA_MAX).double()
        # per-pixel front-to-back transmittance by one cumulative sum of log(1 − α)
        _, counts = torch.unique_consecutive(pix, return_counts=True)
        ends = torch.cumsum(counts, 0)
        start = torch.repeat_interleave(ends - counts, counts)
        cl = torch.zeros(len(alpha) + 1, dtype=torch.float64)
        torch.cumsum(torch.log1p(-alpha), 0, out=cl[1:])
        t_before = torch.exp(cl[:-1] - cl[start])
        t_after = torch.exp(cl[1:] - cl[start])
        w = (alpha * t_before).numpy()
        pix_np = pix.numpy()
        acc = np.bincount(pix_np, w, minlength=n_pix)
        c = col[gid].double().numpy()
        for k in range(3):
            rgb[:, k] = np.bincount(pix_np, w * c[:, k], minlength=n_pix)
        # median depth: the first pair (in depth order) after which transmittance is ≤ ½,
        # taken where the pixel's ray meets that Gaussian, not at its centre's depth
        crossing = (t_after <= 0.5) & (t_before > 0.5)
        ci = torch.nonzero(crossing).squeeze(1)
        g = pr.ids[gid[ci]]
        depth[pix_np[ci.numpy()]] = ray_depths(model.means[g], model.quats[g], model.scales[g],
                                               vm, Kt, pix[ci], width).numpy()
        rgb = rgb / np.maximum(acc, 1e-9)[:, None]
        return (rgb.reshape(height, width, 3), acc.reshape(height, width),
                depth.reshape(height, width))


def ray_depths(means, quats, scales, viewmat, K, pix, width: int):
    """Camera z of the densest point of each Gaussian along its pixel's ray.

    Why: a Gaussian's centre depth, given to every pixel it covers, makes a fronto-parallel
    disc; a flat Gaussian seen at a slant then puts the surface millimetres off the blade
    (pepper-1's reconstruction: a second layer 3–4 mm under leaf 108, where no centre lies,
    enough to make the blade look thick and become tube).  Along the ray ``t·d`` (``d`` with
    unit z) the density peaks at ``t = dᵀΣ⁻¹μ / dᵀΣ⁻¹d`` (camera frame): on a flat Gaussian,
    where the ray crosses its plane."""
    import torch

    from reconstruction.splats.project import quat_to_rotmat

    R = viewmat[:3, :3] @ quat_to_rotmat(quats)  # the Gaussians' axes in the camera frame
    mu = means @ viewmat[:3, :3].T + viewmat[:3, 3]
    inv_s2 = 1.0 / scales.clamp_min(1e-9) ** 2
    u = (pix % width).float()
    v = torch.div(pix, width, rounding_mode="floor").float()
    d = torch.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], torch.ones_like(u)], -1)
    dl = torch.einsum("nji,nj->ni", R, d)  # the ray and the mean in each Gaussian's axes
    ml = torch.einsum("nji,nj->ni", R, mu)
    num = (dl * ml * inv_s2).sum(-1)
    den = (dl * dl * inv_s2).sum(-1)
    t = num / den.clamp_min(1e-30)
    # a ray that misses the Gaussian's plane in front of the camera keeps the centre depth
    return torch.where(t > 1e-6, t, mu[:, 2]).double()


def _backproject(depth: np.ndarray, K: np.ndarray, viewmat: np.ndarray) -> np.ndarray:
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w]
    x = (u - K[0, 2]) / K[0, 0] * depth
    y = (v - K[1, 2]) / K[1, 1] * depth
    p_cam = np.stack([x, y, depth], -1).reshape(-1, 3)
    R, t = viewmat[:3, :3], viewmat[:3, 3]
    return (p_cam - t) @ R  # R.T @ (p − t) per row


def render_views(model, views, K, px, eps2d: float = 0.3, antialiased: bool = False):
    """Back-projected surface pixels of every view: points (n,3), colours (n,3), view index.

    One torch thread, as the trainer: on a shared 2-core machine a second intra-op thread
    waits on a busy core (measured 5× slower here)."""
    import torch

    pts, cols, vid = [np.zeros((0, 3))], [np.zeros((0, 3))], [np.zeros(0, np.int64)]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for i, vm in enumerate(views):
            _one_view(model, vm, K, px, i, pts, cols, vid, eps2d, antialiased)
    finally:
        torch.set_num_threads(threads)
    return np.concatenate(pts), np.concatenate(cols), np.concatenate(vid)


def _one_view(model, vm, K, px, i, pts, cols, vid, eps2d, antialiased) -> None:
    rgb, acc, depth = render_surface(model, vm, K, px, px, eps2d, antialiased)
    m = (acc > ALPHA_MIN) & np.isfinite(depth)
    if m.any():
        pts.append(_backproject(np.where(m, depth, 0.0), K, vm).reshape(px, px, 3)[m])
        cols.append(rgb[m])
        vid.append(np.full(int(m.sum()), i))


def surface_from_splats(path: str | Path, R_zup_input: np.ndarray, scale: float = 1.0,
                        voxel: float = VOXEL) -> SplatSurface:
    """Render ``path`` (a 3DGS PLY) from virtual views and fuse the surface pixels into an
    evenly dense cloud.  ``scale``: metres per input unit (the voxel and footprint are in
    metres); ``R_zup_input``: rows = the z-up axes in input coordinates.  Rendered with the
    blur the model was fitted with (:func:`fit_settings`)."""
    import torch

    from reconstruction.splats.ply import read_ply

    eps2d, antialiased = fit_settings(path)
    model = read_ply(path)
    centres = model.means.detach().numpy().astype(np.float64)
    op = model.opacities.detach().numpy()
    ok = np.isfinite(centres).all(1)
    sure = ok & (op >= OPAQUE)
    if sure.sum() < 10:
        sure = ok & (op >= 0.1)
    if sure.sum() < 10:
        raise ValueError(f"{path}: fewer than 10 opaque Gaussians; no surface to render")
    clean = {k: v.detach().clone() for k, v in model.tensors().items()}
    bad = ~torch.as_tensor(ok)
    if bad.any():  # non-finite Gaussians: fully transparent, at the origin
        clean["means"][bad] = 0.0
        clean["logit_opacities"][bad] = -30.0
    from reconstruction.splats.model import Splats

    model = Splats(**clean)
    z_up = (centres[sure] * scale) @ R_zup_input.T
    lo, hi = np.percentile(z_up, 0.5, 0), np.percentile(z_up, 99.5, 0)
    pad = 0.05 * (hi - lo) + 0.005
    views, K = virtual_cameras(lo - pad, hi + pad, R_zup_input)
    px = int(round(K[0, 2] * 2 + 1))
    if scale != 1.0:  # cameras were placed in metres; the model is in input units
        views = [np.block([[v[:3, :3], v[:3, 3:] / scale], [np.zeros((1, 3)), np.ones((1, 1))]])
                 for v in views]
    p, c, vi = render_views(model, views, K, px, eps2d, antialiased)
    if len(p) == 0:
        raise ValueError(f"{path}: the model renders no opaque surface from any view")
    q, col, nview = fuse(p * scale, c, vi, voxel)
    return SplatSurface(q / scale, col, centres, nview, len(views))


def fuse(p: np.ndarray, c: np.ndarray, vi: np.ndarray, voxel: float = VOXEL):
    """Back-projected pixels (metres) of several views → (points, colours, views per point).

    Kept where ≥ MIN_VIEWS views put a surface within the same CONSISTENT voxel (a speck one
    view alone shows is an edge blur or a floater); thinned to one point per ``voxel``; then
    the two faces a thin blade shows (the front views' and the back views' depths lie a
    Gaussian's thickness apart) are collapsed onto their mid-surface by projecting each point
    on the plane of its neighbourhood where that neighbourhood is a sheet (moving least
    squares, twice), and thinned again."""
    from reconstruction.twin.features import ball_pca, cell_keys, voxelize

    _, inv_c = np.unique(cell_keys(p, CONSISTENT), return_inverse=True)
    inv_c = inv_c.ravel()
    n_views = int(vi.max()) + 1 if len(vi) else 1
    pair = np.unique(inv_c * n_views + vi)  # (cell, view) pairs present
    nview_c = np.bincount(pair // n_views, minlength=int(inv_c.max()) + 1)
    ok = nview_c[inv_c] >= MIN_VIEWS
    p, c, nv = p[ok], c[ok], nview_c[inv_c[ok]]
    if len(p) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64)
    q, col, inv, _ = voxelize(p, voxel, c)
    nview = np.zeros(len(q), np.int64)
    np.maximum.at(nview, inv, nv)
    for _ in range(MLS_STEPS):
        cen, _, vinv, cnt = voxelize(q, MLS_VOXEL)
        ev, evec, _, mu = ball_pca(cen, MLS_RADIUS, weights=cnt)
        n = evec[:, :, 2]
        sheet = (ev[:, 2] < MLS_FLAT * ev[:, 1]) & (ev[:, 1] > MLS_WIDE * ev[:, 0])
        off = ((q - mu[vinv]) * n[vinv]).sum(1)
        q = q - np.where(sheet[vinv], off, 0.0)[:, None] * n[vinv]
    q2, col2, inv2, _ = voxelize(q, voxel, col)
    nview2 = np.zeros(len(q2), np.int64)
    np.maximum.at(nview2, inv2, nview)
    return q2, np.clip(col2, 0, 1), nview2


def labels_for_gaussians(centres: np.ndarray, surface: np.ndarray, labels: np.ndarray,
                         segments: np.ndarray, radius: float = LABEL_RADIUS):
    """Per Gaussian (``centres``, NaN rows allowed): the label and segment of the nearest
    surface point, −1 farther than ``radius`` (hidden inside the pot, floaters); and how
    many Gaussians got one."""
    from scipy.spatial import cKDTree

    lab = np.full(len(centres), -1, dtype=np.int64)
    seg = np.full(len(centres), -1, dtype=np.int64)
    ok = np.isfinite(centres).all(1)
    if len(surface) == 0 or not ok.any():
        return lab, seg, 0
    d, j = cKDTree(surface).query(centres[ok], distance_upper_bound=radius)
    hit = np.isfinite(d)
    idx = np.nonzero(ok)[0][hit]
    lab[idx] = labels[j[hit]]
    seg[idx] = segments[j[hit]]
    return lab, seg, int(hit.sum())
