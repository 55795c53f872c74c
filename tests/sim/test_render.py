"""The simulator's renderer: geometry agrees with OpenCV, truth images are right, markers read."""

import cv2
import numpy as np
import pytest

from drivers.interfaces import CameraIntrinsics
from sim import ids
from sim.plants.model import MarkerGroup, MarkerSpec, Material, Mesh, PotSpec
from sim.plants.pot import pot_tags
from sim.render.camera import PinholeCamera, look_at
from sim.render.contact_sheet import contact_sheet
from sim.render.markers import (
    marker_corners_world,
    marker_part,
    marker_scene_part,
    marker_texture,
)
from sim.render.props import (
    lightbox_parts,
    place_parts,
    turntable_marker_specs,
    turntable_parts,
)
from sim.render.scene import RayScene
from sim.render.shading import Lighting, SensorNoise

DIST = (-0.15, 0.06, 0.0008, -0.0006, -0.01)
INTR = CameraIntrinsics(320, 240, 300.0, 302.0, 161.3, 118.7, DIST)
FLAT = Lighting(shadows=False)


def _quad(cx, cy, z, half, uv_scale=1.0):
    """Axis-aligned square in the plane z, CCW seen from +z (front faces up)."""
    v = np.array([[cx - half, cy - half, z], [cx + half, cy - half, z],
                  [cx + half, cy + half, z], [cx - half, cy + half, z]])
    return Mesh(v, [[0, 1, 2], [0, 2, 3]], v[:, :2] * uv_scale)


def _down_camera(height=0.5, intr=INTR):
    """Camera at (0, 0, height) looking straight down −z."""
    return PinholeCamera(intr, look_at([0, 0, height], [0, 0, 0], up=(0, 1, 0)))


def test_pixel_rays_reproject_to_pixel_centres():
    cam = PinholeCamera(INTR, look_at([0.1, -0.5, 0.3], [0, 0, 0.05]))
    rays = cam.pixel_rays().reshape(-1, 3).astype(np.float64)
    assert np.allclose(np.linalg.norm(rays, axis=1), 1, atol=1e-6)
    uv = cam.project(cam.center + 0.7 * rays)
    u, v = np.meshgrid(np.arange(INTR.width), np.arange(INTR.height))
    err = np.hypot(uv[:, 0] - u.ravel(), uv[:, 1] - v.ravel())
    assert err.max() < 1e-3


def test_triangle_lands_where_projectpoints_says():
    tri = np.array([[-0.12, -0.08, 0.0], [0.13, -0.05, 0.0], [0.02, 0.11, 0.0]])
    mesh = Mesh(tri, [[0, 1, 2]])
    cam = PinholeCamera(INTR, look_at([0.05, -0.35, 0.3], [0, 0, 0]))
    res = RayScene([(mesh, 7, Material())]).render(cam, noise=None, lighting=FLAT)
    hit = res.ids == 7
    assert hit.sum() > 2000
    # densely sampled (curved, distorted) edges; pixel centres inside them, even-odd rule
    s = np.linspace(0, 1, 100, endpoint=False)[:, None]
    edge = np.concatenate([tri[i] + s * (tri[(i + 1) % 3] - tri[i]) for i in range(3)])
    poly = cam.project(edge)
    a, b = poly, np.roll(poly, -1, axis=0)
    v, u = np.nonzero(cv2.dilate(hit.astype(np.uint8), np.ones((5, 5), np.uint8)))
    u, v = u[:, None].astype(float), v[:, None].astype(float)
    crosses = (a[:, 1] > v) != (b[:, 1] > v)
    x_at = a[:, 0] + (v - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1] + 1e-300)
    ref = np.zeros_like(hit)
    ref[v[:, 0].astype(int), u[:, 0].astype(int)] = (crosses & (u < x_at)).sum(1) % 2 == 1
    # disagreement only in pixels whose centre is within a hair of the projected edge
    assert (hit != ref).sum() <= 3, np.argwhere(hit != ref)
    assert np.abs(np.argwhere(hit).mean(0) - np.argwhere(ref).mean(0)).max() < 0.05


def test_depth_of_fronto_parallel_plane_and_ids():
    cam = _down_camera(0.5)
    near = _quad(0.0, 0.0, 0.1, 0.05)  # 0.4 m from the camera, occludes part of the far one
    far = _quad(0.0, 0.0, 0.0, 0.5)
    res = RayScene([(far, 3, Material()), (near, 5, Material())]).render(
        cam, noise=None, lighting=FLAT)
    assert res.depth.dtype == np.float32 and res.ids.dtype == np.int32
    assert res.rgb.shape == (INTR.height, INTR.width, 3) and res.rgb.dtype == np.uint8
    assert set(np.unique(res.ids)) == {3, 5}
    assert np.allclose(res.depth[res.ids == 5], 0.4, atol=1e-5)
    assert np.allclose(res.depth[res.ids == 3], 0.5, atol=1e-5)
    # the near square's footprint is where its corners project
    corners = cam.project(near.vertices)
    u, v = np.argwhere(res.ids == 5)[:, ::-1].T
    assert abs(u.min() - corners[:, 0].min()) < 1.5 and abs(v.max() - corners[:, 1].max()) < 1.5


def test_misses_are_empty():
    cam = _down_camera(0.5)
    res = RayScene([(_quad(0.0, 0.0, 0.0, 0.02), 9, Material())]).render(
        cam, noise=None, lighting=FLAT, normals=True)
    miss = res.ids == 0
    assert miss.mean() > 0.9
    assert np.isinf(res.depth[miss]).all() and np.isfinite(res.depth[~miss]).all()
    assert (res.normals[miss] == 0).all()
    assert np.allclose(res.normals[~miss], [0, 0, 1], atol=1e-5)  # facing the camera
    bg = res.rgb[miss].astype(float).mean(0)
    assert bg.min() > 200  # bright lightbox background
    empty = RayScene([]).render(cam, noise=None)
    assert (empty.ids == 0).all()


def test_leaf_underside_uses_back_colour():
    leaf = Material(kind="leaf", color=(0.6, 0.05, 0.05), back_color=(0.05, 0.05, 0.6),
                    noise=0.0)
    scene = RayScene([(_quad(0.0, 0.0, 0.0, 0.05), 11, leaf)])
    top = scene.render(_down_camera(0.4), noise=None, lighting=FLAT)
    under = scene.render(PinholeCamera(INTR, look_at([0, 0, -0.4], [0, 0, 0], up=(0, 1, 0))),
                         noise=None, lighting=FLAT, normals=True)
    t = top.rgb[top.ids == 11].astype(float).mean(0)
    b = under.rgb[under.ids == 11].astype(float).mean(0)
    assert t[0] > 2 * t[2] and b[2] > 2 * b[0]
    assert np.allclose(under.normals[under.ids == 11], [0, 0, -1], atol=1e-5)


def test_leaf_uv_pattern_is_fixed_to_the_surface():
    """The same leaf seen from two angles shows its midrib at the same surface place."""
    leaf = Material(kind="leaf", color=(0.1, 0.3, 0.05), noise=0.0)
    v = np.array([[0, -0.03, 0], [0.1, -0.03, 0], [0.1, 0.03, 0], [0, 0.03, 0.0]])
    mesh = Mesh(v - [0.05, 0, 0], [[0, 1, 2], [0, 2, 3]], v[:, :2])  # u along x, v across
    scene = RayScene([(mesh, 4, leaf)])
    cam = _down_camera(0.3)
    res = scene.render(cam, noise=None, lighting=FLAT)
    col = res.rgb[:, :, 1].astype(float)
    row = np.round(cam.project([[0.0, 0.0, 0.0]])[0, ::-1]).astype(int)
    midrib = col[row[0], row[1]]
    off_rib = col[row[0] + 6, row[1]]  # ~4 mm across the blade
    assert midrib > off_rib + 10


def test_render_is_deterministic_given_rng():
    parts = place_parts(turntable_parts(markers=turntable_marker_specs(n=2)), np.eye(4))
    scene = RayScene(parts + lightbox_parts())
    cam = PinholeCamera(INTR, look_at([0, -0.5, 0.35], [0, 0, 0]))
    a = scene.render(cam, rng=np.random.default_rng(3))
    b = scene.render(cam, rng=np.random.default_rng(3))
    c = scene.render(cam, rng=np.random.default_rng(4))
    assert np.array_equal(a.rgb, b.rgb)
    assert not np.array_equal(a.rgb, c.rgb)
    assert np.array_equal(a.ids, c.ids) and np.array_equal(a.depth, c.depth)
    diff = a.rgb.astype(float) - c.rgb.astype(float)
    assert 0.5 < diff.std() < 6  # sensor noise of a few levels, not garbage
    brighter = scene.render(cam, rng=np.random.default_rng(3), exposure=1.3)
    assert brighter.rgb.astype(float).mean() > a.rgb.astype(float).mean() + 5


def test_invalid_camera_is_refused():
    T = np.eye(4)
    T[0, 0] = 1.1
    with pytest.raises(ValueError, match="orthonormal"):
        PinholeCamera(INTR, T)
    with pytest.raises(ValueError, match="det"):
        PinholeCamera(INTR, np.diag([1.0, 1.0, -1.0, 1.0]))
    T = np.eye(4)
    T[0, 3] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        PinholeCamera(INTR, T)
    with pytest.raises(ValueError, match="4×4"):
        PinholeCamera(INTR, np.eye(3))
    with pytest.raises(ValueError, match="positive"):
        CameraIntrinsics(0, 240, 300.0, 300.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="parallel"):
        look_at([0, 0, 1], [0, 0, 0], up=(0, 0, 1))


def test_bad_parts_are_refused():
    with pytest.raises(ValueError, match="component id"):
        RayScene([(_quad(0, 0, 0, 0.1), 0, Material())])
    with pytest.raises(ValueError, match="kind"):
        RayScene([(_quad(0, 0, 0, 0.1), 1, Material(kind="glass"))])
    no_uv = Mesh(_quad(0, 0, 0, 0.1).vertices, [[0, 1, 2]])
    with pytest.raises(ValueError, match="uv"):
        RayScene([(no_uv, 1, Material(kind="leaf"))])


def test_marker_quad_geometry_and_texture():
    spec = MarkerSpec("DICT_4X4_50", 5, 0.06, np.eye(4))
    mesh, mat = marker_part(spec, np.eye(4), 1234)
    assert mat.kind == "texture" and mat.texture.shape[0] == mat.texture.shape[1]
    side = np.ptp(mesh.vertices[:, 0])
    assert side == pytest.approx(0.06 * 8 / 6)  # one module of white around the black border
    n = np.cross(*(mesh.triangles()[:, 1:] - mesh.triangles()[:, :1]).transpose(1, 0, 2))
    assert (n[:, 2] > 0).all()  # front faces +z of the marker
    tex = marker_texture("DICT_4X4_50", 5)
    m = tex.shape[0] // 8
    assert (tex[:m] == 255).all() and (tex[m:2 * m, m:-m] == 0).all()
    with pytest.raises(ValueError):
        marker_texture("DICT_4X4_50", 50)
    with pytest.raises(ValueError):
        marker_texture("DICT_NOPE", 0)


def test_marker_on_turntable_is_detected_at_its_true_corners():
    specs = turntable_marker_specs()
    ang = 0.4  # the table turned: parts are placed with T_world_turntable
    T_wt = np.eye(4)
    T_wt[:3, :3] = cv2.Rodrigues(np.array([0.0, 0.0, ang]))[0]
    scene = RayScene(place_parts(turntable_parts(), T_wt) + lightbox_parts())
    front = 6  # marker 6 sits at 270°: toward the cameras (−y) before the turn
    target = marker_corners_world(specs[front], T_wt).mean(0)
    el = np.deg2rad(35)
    eye = target + 0.6 * np.array([0.0, -np.cos(el), np.sin(el)])
    intr = CameraIntrinsics(640, 360, 540.0, 540.0, 321.3, 179.1, (-0.12, 0.05, 5e-4, -3e-4, 0))
    cam = PinholeCamera(intr, look_at(eye, target))
    res = scene.render(cam, rng=np.random.default_rng(0))
    assert (res.ids == ids.TURNTABLE_MARKER_BASE + front).sum() > 500
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50),
                                  params)
    corners, found, _ = det.detectMarkers(cv2.cvtColor(res.rgb, cv2.COLOR_RGB2GRAY))
    assert found is not None
    found = found.ravel().tolist()
    assert front in found and set(found) <= set(range(8)) and len(found) >= 4
    errs = {}
    for c, i in zip(corners, found, strict=True):
        truth = cam.project(marker_corners_world(specs[i], T_wt))
        errs[i] = np.linalg.norm(c.reshape(4, 2) - truth, axis=1)
    assert errs[front].max() < 1.5, errs[front]  # same corner order as cv2.aruco, too
    assert np.median(np.concatenate(list(errs.values()))) < 1.0


def test_pot_tags_render_as_one_part_and_read_at_their_true_corners():
    pot = PotSpec(radius_bottom=0.05, radius_top=0.065, height=0.11, soil_depth=0.015)
    tags = pot_tags(pot)
    mesh, mat = marker_part(tags, np.eye(4), ids.POT_MARKER)
    assert len(mesh.faces) == 2 * len(tags) and mat.texture.shape == (256, 256)  # 2×2 atlas
    with pytest.raises(ValueError, match="duplicate"):
        marker_part(MarkerGroup([tags.markers[0], tags.markers[0]]), np.eye(4), 1)
    scene = RayScene([marker_scene_part(tags, np.eye(4), ids.POT_MARKER)] + lightbox_parts())
    intr = CameraIntrinsics(640, 360, 540.0, 540.0, 321.3, 179.1, (-0.12, 0.05, 5e-4, -3e-4, 0))
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50),
                                  cv2.aruco.DetectorParameters())
    for k, m in enumerate(tags):  # look at each tag from the side it faces
        target = m.T_parent_marker[:3, 3]
        cam = PinholeCamera(intr, look_at(target + 0.35 * m.T_parent_marker[:3, 2], target))
        res = scene.render(cam, rng=np.random.default_rng(k))
        corners, found, _ = det.detectMarkers(cv2.cvtColor(res.rgb, cv2.COLOR_RGB2GRAY))
        assert found is not None and m.marker_id in found.ravel(), (k, found)
        c = corners[list(found.ravel()).index(m.marker_id)].reshape(4, 2)
        truth = cam.project(marker_corners_world(m, np.eye(4)))
        assert np.linalg.norm(c - truth, axis=1).max() < 1.5


def test_lightbox_is_open_toward_the_cameras():
    scene = RayScene(lightbox_parts() + turntable_parts(markers=[]))
    o = np.array([[0.0, -0.6, 0.3], [0.0, -0.6, 0.3], [0.0, 0.0, 0.3]], np.float32)
    d = np.array([[0.0, -1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]], np.float32)
    prim, t, _, _ = scene.cast(o, d)
    assert prim[0] == -1  # looking out of the open front: nothing
    assert scene.tri_cid[prim[1]] == ids.LIGHTBOX and t[1] == pytest.approx(1.1, abs=1e-5)
    assert scene.tri_cid[prim[2]] == ids.TURNTABLE and t[2] == pytest.approx(0.3, abs=1e-5)


def test_contact_sheet_tiles_and_labels():
    imgs = [np.full((90, 160, 3), k * 40, np.uint8) for k in range(5)]
    imgs.append(np.linspace(0, 1, 90 * 160).reshape(90, 160).astype(np.float32))
    sheet = contact_sheet(imgs, [f"v{k}" for k in range(6)], columns=4, max_width=400)
    assert sheet.dtype == np.uint8 and sheet.ndim == 3
    assert sheet.shape[1] == 400 and sheet.shape[0] == 2 * (round(90 * 100 / 160) + 16)
    with pytest.raises(ValueError):
        contact_sheet(imgs, ["a"], columns=2)


def test_soft_shadow_under_a_leaf_and_vignetting():
    floor = (_quad(0.0, 0.0, 0.0, 0.12), 2, Material(noise=0.0, color=(0.6, 0.6, 0.6)))
    leaf = (_quad(0.0, 0.03, 0.04, 0.025), 3, Material(noise=0.0))
    scene = RayScene([floor, leaf])
    cam = PinholeCamera(INTR, look_at([0.0, -0.35, 0.3], [0, 0, 0]))
    lit = scene.render(cam, noise=None, lighting=FLAT)
    shaded = scene.render(cam, noise=None)  # shadows on (default lighting)
    assert (lit.ids == 0).any()  # some rays miss: exercises the partial-hit path
    below = cam.project([[0.0, 0.03 + 0.005, 0.0]])[0]  # the floor under the leaf (softbox
    u, v = np.round(below).astype(int)  # leans slightly toward +y), seen past its front edge
    assert lit.ids[v, u] == 2 and shaded.rgb[v, u].mean() < lit.rgb[v, u].mean() - 8
    far = np.argwhere((lit.ids == 2) & (np.abs(lit.rgb.astype(int) - shaded.rgb).max(2) == 0))
    assert len(far) > 1000  # the open floor is untouched by the shadow pass
    vig = scene.render(cam, noise=SensorNoise(read_noise=0.0, shot_noise=0.0, vignetting=0.3),
                       lighting=FLAT)
    assert vig.rgb[0, 0].mean() < 0.9 * lit.rgb[0, 0].mean()  # 0.7 linear ≈ 0.86 in sRGB
    c = (INTR.height // 2, INTR.width // 2)
    assert abs(int(vig.rgb[c].mean()) - int(lit.rgb[c].mean())) <= 1
    soft = scene.render(cam, noise=SensorNoise(read_noise=0.0, shot_noise=0.0, blur=1.0),
                        lighting=FLAT)
    step = [np.abs(np.diff(r.rgb[..., 1].astype(int), axis=1)).max() for r in (lit, soft)]
    assert step[1] < 0.7 * step[0]  # optics blur softens the hard ray-cast edges


def test_malformed_part_says_what_is_wrong():
    spec = MarkerSpec("DICT_4X4_50", 1, 0.03, np.eye(4))
    with pytest.raises(TypeError, match="component_id"):
        RayScene([marker_part(spec, np.eye(4), ids.POT_MARKER)])
    scene = RayScene([marker_scene_part(spec, np.eye(4), ids.POT_MARKER)])
    assert (scene.tri_cid == ids.POT_MARKER).all()
