"""One Embree scene over every triangle of the station, rendered per camera.

Ray casting (not rasterising) because each pixel's ray is taken exactly through the distorted
lens, and the same cast gives depth and per-pixel component ids for free.  The scene is built
once per turntable stop (the caller re-places the plant) and rendered for many cameras.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np
from embreex import rtcore_scene as rtcs
from embreex.mesh_construction import TriangleMesh

from sim.plants.model import Material, Mesh
from sim.render.camera import PinholeCamera
from sim.render.shading import (
    Lighting,
    SensorNoise,
    TextureSampler,
    _unit,
    expose,
    irradiance,
    shade_leaf,
    shade_plain,
)

_KINDS = ("leaf", "plain", "texture")
DEFAULT_NOISE = SensorNoise()
DEFAULT_LIGHTING = Lighting()
_THREADS = max(1, min(4, os.cpu_count() or 1))
_POOL: ThreadPoolExecutor | None = None


def _pool() -> ThreadPoolExecutor:
    global _POOL
    if _POOL is None:
        _POOL = ThreadPoolExecutor(_THREADS, thread_name_prefix="raycast")
    return _POOL


def _forget_pool() -> None:  # a forked child has no pool threads: make a fresh pool there
    global _POOL
    _POOL = None


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool)


@dataclass
class RenderResult:
    """What a render gives: the image and, per pixel, the ground truth behind it."""

    rgb: np.ndarray  # H×W×3 uint8, sRGB
    depth: np.ndarray  # H×W float32, camera z in metres, +inf where nothing was hit
    ids: np.ndarray  # H×W int32, component id, 0 = nothing hit
    normals: np.ndarray | None = None  # H×W×3 float32, world, facing the camera; 0 = nothing


class RayScene:
    """Triangles of ``parts`` = [(mesh_in_world, component_id, material), ...] in one BVH."""

    def __init__(self, parts: list[tuple[Mesh, int, Material]]):
        verts, faces, cids, mats, uvs, has_uv = [], [], [], [], [], []
        self.materials: list[Material] = []
        mat_index: dict[int, int] = {}
        n_verts = 0
        for k, part in enumerate(parts):
            if not (isinstance(part, tuple | list) and len(part) == 3
                    and isinstance(part[0], Mesh) and isinstance(part[2], Material)):
                what = f"a {len(part)}-tuple" if isinstance(part, tuple | list) else type(part)
                raise TypeError(f"part {k}: expected (Mesh, component_id, Material), got {what}"
                                " (marker_part returns (Mesh, Material): add its id)")
            mesh, cid, mat = part
            if int(cid) < 1 or int(cid) > np.iinfo(np.int32).max:
                raise ValueError(f"part {k}: component id must be ≥ 1 (0 means nothing), got {cid}")
            if mat.kind not in _KINDS:
                raise ValueError(f"part {k}: unknown material kind {mat.kind!r}, not in {_KINDS}")
            if mat.kind in ("leaf", "texture") and mesh.uv is None:
                raise ValueError(f"part {k}: a {mat.kind!r} material needs mesh uv")
            if mat.kind == "texture" and mat.texture is None:
                raise ValueError(f"part {k}: a 'texture' material needs a texture image")
            if not len(mesh.faces):
                continue
            if id(mat) not in mat_index:
                mat_index[id(mat)] = len(self.materials)
                self.materials.append(mat)
            if not np.all(np.isfinite(mesh.vertices)):
                raise ValueError(f"part {k} (id {cid}): mesh has non-finite vertices")
            nf = len(mesh.faces)
            verts.append(mesh.vertices)
            faces.append(mesh.faces + n_verts)
            n_verts += len(mesh.vertices)
            cids.append(np.full(nf, int(cid), np.int32))
            mats.append(np.full(nf, mat_index[id(mat)], np.int32))
            uvs.append(mesh.uv[mesh.faces] if mesh.uv is not None else np.zeros((nf, 3, 2)))
            has_uv.append(np.full(nf, mesh.uv is not None))
        V = np.concatenate(verts) if verts else np.zeros((0, 3))
        F = np.concatenate(faces) if faces else np.zeros((0, 3), np.int64)
        tri = V[F]
        self.n_triangles = len(F)
        self.tri_cid = np.concatenate(cids) if cids else np.zeros(0, np.int32)
        self.tri_mat = np.concatenate(mats) if mats else np.zeros(0, np.int32)
        self.tri_uv = (np.concatenate(uvs) if uvs else np.zeros((0, 3, 2))).astype(np.float32)
        self.tri_has_uv = np.concatenate(has_uv) if has_uv else np.zeros(0, bool)
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # CCW front = +normal
        area2 = np.linalg.norm(cross, axis=1)
        self.tri_normal = (cross / np.maximum(area2, 1e-30)[:, None]).astype(np.float32)
        uv = self.tri_uv.astype(np.float64)
        e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
        uv_area2 = np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
        self.tri_uv_per_m = np.sqrt(uv_area2 / np.maximum(area2, 1e-30)).astype(np.float32)
        self._samplers = {i: TextureSampler(m.texture, m.color) for i, m in
                          enumerate(self.materials) if m.kind == "texture"}
        self._embree = None
        if len(F):  # indexed (shared vertices) builds ~2× faster than a triangle soup
            self._embree = rtcs.EmbreeScene()
            self._mesh = TriangleMesh(self._embree, np.ascontiguousarray(V, np.float32),
                                      np.ascontiguousarray(F, np.int32))
            self.cast(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32))  # commit BVH

    # ------------------------------------------------------------------------------------
    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, ...]:
        """First hits: (triangle index or −1, t, b1, b2) per ray, cast on a few threads."""
        n = len(dirs)
        if self._embree is None or n == 0:
            return (np.full(n, -1, np.int32), np.full(n, np.inf, np.float32),
                    np.zeros(n, np.float32), np.zeros(n, np.float32))
        origins = np.ascontiguousarray(origins, np.float32)
        dirs = np.ascontiguousarray(dirs, np.float32)
        chunks = np.linspace(0, n, min(_THREADS, max(1, n // 4096)) + 1).astype(int)
        jobs = [_pool().submit(self._embree.run, origins[a:b], dirs[a:b], None, "INTERSECT", 1)
                for a, b in zip(chunks[:-1], chunks[1:], strict=True)]
        res = [j.result() for j in jobs]
        cat = {k: np.concatenate([r[k] for r in res]) for k in ("primID", "geomID", "tfar", "u",
                                                                 "v")}
        prim = np.where(cat["geomID"] >= 0, cat["primID"], -1).astype(np.int32)
        t = np.where(prim >= 0, cat["tfar"], np.inf).astype(np.float32)
        return prim, t, cat["u"], cat["v"]

    # ------------------------------------------------------------------------------------
    def render(self, camera: PinholeCamera, *, exposure: float = 1.0,
               noise: SensorNoise | None = DEFAULT_NOISE, rng: np.random.Generator | None = None,
               lighting: Lighting = DEFAULT_LIGHTING, normals: bool = False) -> RenderResult:
        """Render one view: shaded sRGB image with depth, ids (and normals) per pixel.

        Deterministic given ``rng`` (only the sensor noise draws from it; ``rng=None`` draws
        fresh noise each call).
        """
        if not (np.isfinite(exposure) and exposure >= 0):
            raise ValueError(f"exposure must be finite and ≥ 0, got {exposure}")
        H, W = camera.height, camera.width
        dirs = camera.pixel_rays().reshape(-1, 3)
        o = camera.center.astype(np.float32)
        origins = np.broadcast_to(o, dirs.shape)
        prim, t, b1, b2 = self.cast(origins, dirs)
        hit = np.flatnonzero(prim >= 0)
        n_hit = len(hit)

        ids = np.zeros(H * W, np.int32)
        depth = np.full(H * W, np.inf, np.float32)
        lin = np.empty((H * W, 3), np.float32)
        lin[:] = np.asarray(lighting.background, np.float32)
        nrm_img = np.zeros((H * W, 3), np.float32) if normals else None

        if n_hit == H * W:  # the usual case inside the lightbox: no gathers needed
            hit = slice(None)
        if n_hit:
            p_, t_, d_ = prim[hit], t[hit], dirs[hit]
            ids[hit] = self.tri_cid[p_]
            depth[hit] = t_ * camera.camera_rays().reshape(-1, 3)[hit, 2]
            n = self.tri_normal[p_]
            cos = np.einsum("ij,ij->i", n, d_)
            front = cos <= 0
            n = np.where(front[:, None], n, -n)
            if normals:
                nrm_img[hit] = n
            bb1, bb2 = b1[hit][:, None], b2[hit][:, None]
            uvt = self.tri_uv[p_]
            uv = uvt[:, 0] + bb1 * (uvt[:, 1] - uvt[:, 0]) + bb2 * (uvt[:, 2] - uvt[:, 0])
            f = np.float32(0.5 / camera.intrinsics.fx + 0.5 / camera.intrinsics.fy)
            footprint = t_ * f / np.sqrt(np.maximum(np.abs(cos), 0.1))
            albedo = self._albedo(p_, uv, front, footprint)
            vis = None
            if lighting.shadows:
                vis = self._softbox_visibility(H, W, hit, origins[hit] + t_[:, None] * d_, n,
                                               lighting)
            E, spec = irradiance(n, -d_, lighting, vis)
            ks = np.array([m.specular for m in self.materials], np.float32)[self.tri_mat[p_]]
            lin[hit] = albedo * E[:, None] + (ks * spec)[:, None]
        rgb = expose(lin.reshape(H, W, 3), camera.intrinsics, exposure, noise, rng)
        return RenderResult(rgb, depth.reshape(H, W), ids.reshape(H, W),
                            None if nrm_img is None else nrm_img.reshape(H, W, 3))

    # ------------------------------------------------------------------------------------
    def _albedo(self, prim, uv, front, footprint) -> np.ndarray:
        mat = self.tri_mat[prim]
        out = np.empty((len(prim), 3), np.float32)
        counts = np.bincount(mat, minlength=len(self.materials))
        order = np.argsort(mat, kind="stable")  # one sort, then each material is a run
        ends = np.cumsum(counts)
        for k in np.flatnonzero(counts):
            sel = order[ends[k] - counts[k]:ends[k]] if counts[k] < len(mat) else slice(None)
            m = self.materials[k]
            if m.kind == "leaf":
                out[sel] = shade_leaf(m, uv[sel], front[sel], footprint[sel])
            elif m.kind == "texture":
                out[sel] = self._samplers[k].sample(uv[sel], self.tri_uv_per_m[prim[sel]],
                                                    footprint[sel])
            else:
                tri = prim[sel]
                has = self.tri_has_uv[tri]
                out[sel] = shade_plain(m, uv[sel] if has.all() else None, tri, footprint[sel])
        return out

    def _softbox_visibility(self, H, W, hit, points, n, L: Lighting) -> np.ndarray:
        """Soft shadow factor per hit pixel: one ray per 2×2 block toward one of 9 points of
        the softbox (a 3×3-tiled pattern), then a 3×3 blur so every pixel averages all 9."""
        full = np.full(H * W, -1, np.int64)
        full[hit] = np.arange(len(points))
        h2, w2 = (H + 1) // 2, (W + 1) // 2
        grid = full.reshape(H, W)[::2, ::2]
        sample = grid.ravel()
        ok = np.flatnonzero(sample >= 0)
        src = sample[ok]
        by, bx = np.divmod(ok, w2)
        k = (by % 3) * 3 + (bx % 3)
        ls = _unit(L.softbox_dir)
        e1 = _unit(np.cross(ls, [1.0, 0.0, 0.0] if abs(ls[0]) < 0.9 else [0.0, 1.0, 0.0]))
        e2 = np.cross(ls, e1)
        phi = np.arange(9) * 2.39996323  # golden-angle spiral over the softbox disc
        rad = np.tan(L.softbox_half_angle) * np.sqrt((np.arange(9) + 0.5) / 9)
        dirs9 = ls + rad[:, None] * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
        dirs9 = (dirs9 / np.linalg.norm(dirs9, axis=1, keepdims=True)).astype(np.float32)
        d = dirs9[k]
        org = points[src] + 2e-4 * n[src] + 1e-4 * d
        prim, _, _, _ = self.cast(org, d)
        blocked = prim >= 0
        if L.shadow_ignore_ids:
            blocked &= ~np.isin(self.tri_cid[np.maximum(prim, 0)], L.shadow_ignore_ids)
        vis_small = np.ones(h2 * w2, np.float32)
        vis_small[ok] = 1.0 - blocked
        vis_small = cv2.blur(vis_small.reshape(h2, w2), (3, 3), borderType=cv2.BORDER_REPLICATE)
        vis = cv2.resize(vis_small, (w2 * 2, h2 * 2), interpolation=cv2.INTER_LINEAR)[:H, :W]
        return 1.0 - L.shadow_strength * (1.0 - vis.ravel()[hit])
