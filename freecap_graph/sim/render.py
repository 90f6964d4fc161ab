"""Preview images: ray-cast the posed meshes and the ground into a camera, Lambert shading.

The pinhole camera is a ray grid like the LiDAR's: triangles are projected to pixels, the
pixel centres inside each triangle's box are tested (``sim.lidar`` caster), and the
closest hit per pixel is shaded. The ground is a grey checkerboard of 1 m squares.
Low resolution by default (``render.width_px``); images are BGR ``uint8`` for
``cv2.imwrite``.
"""

from __future__ import annotations

import numpy as np

from freecap_graph.core.types import CameraIntrinsics
from freecap_graph.sim.cameras import SimCamera, world_to_camera
from freecap_graph.sim.lidar import MeshObject, closest_per_ray, expand_pairs, intersect_pairs
from freecap_graph.sim.params import RenderParams
from freecap_graph.sim.posing import Poser
from freecap_graph.sim.scene import Scene

_LIGHT_W = np.array([0.4, 0.3, 1.0]) / np.linalg.norm([0.4, 0.3, 1.0])
_AMBIENT = 0.3
_SKY_BGR = np.array([235, 206, 170], np.uint8)
_PALETTE_BGR = np.array([[60, 80, 220], [70, 180, 70], [220, 120, 50], [40, 190, 230],
                         [180, 80, 180], [200, 200, 60], [90, 90, 160], [60, 140, 240],
                         [150, 220, 140], [230, 160, 160], [120, 60, 40], [40, 120, 120]],
                        float)
_CLUTTER_BGR = np.array([110, 110, 110], float)


def render_frame(wTc: np.ndarray, intr: CameraIntrinsics, objects: list[MeshObject],
                 colours_bgr: list[np.ndarray], width_px: int) -> np.ndarray:
    """Render one image.

    Args:
        wTc: (4, 4) camera pose.
        intr: full-resolution intrinsics (scaled to ``width_px``; distortion ignored).
        objects: posed meshes; ``colours_bgr`` one (3,) albedo per object.
    Returns:
        (H, W, 3) uint8 BGR image.
    """
    s = width_px / intr.width_px
    W, H = int(width_px), max(1, round(intr.height_px * s))
    fx, fy, cx, cy = intr.fx * s, intr.fy * s, intr.cx * s, intr.cy * s
    eye = wTc[:3, 3]
    R = wTc[:3, :3]
    rows, cols, tris, alb = [], [], [], []
    for ob, colour in zip(objects, colours_bgr):
        pc = world_to_camera(wTc, ob.vertices_w)
        z = pc[:, 2]
        f = ob.faces
        front = np.all(z[f] > 0.05, axis=1)
        f = f[front]
        if len(f) == 0:
            continue
        u = fx * pc[:, 0] / np.maximum(z, 1e-9) + cx
        v = fy * pc[:, 1] / np.maximum(z, 1e-9) + cy
        c_lo = np.maximum(np.ceil(u[f].min(1)), 0).astype(np.int64)
        c_hi = np.minimum(np.floor(u[f].max(1)), W - 1).astype(np.int64)
        r_lo = np.maximum(np.ceil(v[f].min(1)), 0).astype(np.int64)
        r_hi = np.minimum(np.floor(v[f].max(1)), H - 1).astype(np.int64)
        t_idx, r, c = expand_pairs(r_lo, r_hi, c_lo, c_hi)
        rows.append(r)
        cols.append(c)
        tris.append(ob.vertices_w[f[t_idx]])
        alb.append(np.broadcast_to(colour, (len(t_idx), 3)))
    pix = np.arange(H * W)
    pr, pcol = np.divmod(pix, W)
    d_all = np.stack([(pcol - cx) / fx, (pr - cy) / fy, np.ones(H * W)], 1) @ R.T
    d_all /= np.linalg.norm(d_all, axis=1, keepdims=True)
    img = np.empty((H * W, 3))
    img[:] = _SKY_BGR
    depth = np.full(H * W, np.inf)
    # Ground plane z = 0.
    down = d_all[:, 2] < -1e-9
    tg = np.where(down, -eye[2] / np.where(down, d_all[:, 2], -1.0), np.inf)
    g = np.isfinite(tg)
    gp = eye + d_all[g] * tg[g, None]
    check = (np.floor(gp[:, 0]) + np.floor(gp[:, 1])) % 2
    shade = _AMBIENT + (1 - _AMBIENT) * _LIGHT_W[2]
    img[g] = (150.0 + 40.0 * check)[:, None] * shade
    depth[g] = tg[g]
    if rows:
        r, c = np.concatenate(rows), np.concatenate(cols)
        tri, albedo = np.concatenate(tris), np.concatenate(alb)
        ray = r * W + c
        hit, t = intersect_pairs(eye, d_all[ray], tri)
        ray, t, tri, albedo = ray[hit], t[hit], tri[hit], albedo[hit]
        best = closest_per_ray(ray, t)
        ray, t, tri, albedo = ray[best], t[best], tri[best], albedo[best]
        closer = t < depth[ray]
        ray, tri, albedo = ray[closer], tri[closer], albedo[closer]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        n *= -np.sign(np.sum(n * d_all[ray], axis=1, keepdims=True) + 1e-12)  # face the eye
        lam = _AMBIENT + (1 - _AMBIENT) * np.clip(n @ _LIGHT_W, 0.0, 1.0)
        img[ray] = albedo * lam[:, None]
    return np.clip(img, 0, 255).astype(np.uint8).reshape(H, W, 3)


def render_camera(scene: Scene, cam: SimCamera, model, rp: RenderParams
                  ) -> list[tuple[int, np.ndarray]]:
    """Render ``rp.frames`` frames of ``cam``, evenly spread over its frames.

    Returns:
        (frame index, BGR image) pairs.
    """
    F = len(cam.times_s)
    idx = np.unique(np.linspace(0, F - 1, min(rp.frames, F)).round().astype(int))
    faces = np.asarray(model.faces, np.int64)
    poser = Poser(model)
    out = []
    for k in idx:
        t = cam.times_s[k:k + 1]
        objects, colours = [], []
        for person in scene.people:
            th, tr = person.sample(t)
            v = poser.vertices(th, person.beta, tr)[0]
            objects.append(MeshObject(v, faces, person.person_id))
            colours.append(_PALETTE_BGR[person.person_id % len(_PALETTE_BGR)])
        for j, o in enumerate(scene.clutter):
            objects.append(MeshObject(*o.mesh(), -2 - j))
            colours.append(_CLUTTER_BGR)
        out.append((int(k), render_frame(cam.wTc[k], cam.intrinsics, objects, colours,
                                         rp.width_px)))
    return out
