"""Fast rendering of the simulated scene for recordings: a painter's rasteriser.

``sim.render`` ray-casts every pixel (exact, but about a second per small image); a
recording needs thousands of frames at 960x540 or more. Here:

- the body mesh is decimated once by vertex clustering (``decimate_body_mesh``: cells of
  ``cell_m`` on the rest shape, never merging two limbs; 26.7k faces to about 3k), and only
  the kept vertices are skinned (``pose_mesh``, exact LBS on the subset);
- each vertex has a body part from its dominant skinning joint (shirt, trousers, skin, hair,
  shoes...) and each person an outfit (``random_outfit``), so people differ in clothing;
- a frame (``render_view``) is a sky with a far skyline, a textured ground (a sports court on
  grass, warped into the image by the ground-plane homography, two levels of detail and
  haze by distance), soft contact shadows, then every front-facing triangle of every mesh
  sorted far to near and filled with ``cv2.fillConvexPoly`` (Lambert shading per face).

Pixel convention: OpenCV's (pixel centres at integer coordinates), with 4 bits of sub-pixel
precision. Images are BGR ``uint8``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Body parts of a vertex, from its dominant skinning joint (SMPL-24 order).
PARTS = ("skin", "hair", "torso", "upper_arm", "forearm", "hips", "thigh", "shin", "foot")
_JOINT_PART = ("hips", "thigh", "thigh", "torso", "shin", "shin", "torso", "foot", "foot",
               "torso", "foot", "foot", "skin", "torso", "torso", "skin", "upper_arm",
               "upper_arm", "forearm", "forearm", "skin", "skin", "skin", "skin")
# Joints whose vertices are never merged with another group's (legs, arms, head, torso).
_JOINT_GROUP = (0, 1, 2, 0, 1, 2, 0, 1, 2, 0, 1, 2, 5, 0, 0, 5, 3, 4, 3, 4, 3, 4, 3, 4)
_HEAD_JOINT = 15
_HAIR_ABOVE_M = 0.06     # head vertices this far above the head joint are hair
_HAIR_BEHIND_M = 0.0     # ... and those behind it (and not below the ear line)
_HAIR_EAR_BELOW_M = 0.03

_SUN_W = np.array([0.45, 0.3, 1.0]) / np.linalg.norm([0.45, 0.3, 1.0])
_AMBIENT = 0.42
_SKY_FILL = 0.12
_NEAR_M = 0.1
_SUBPIXEL_BITS = 4

# BGR palettes (0-255).
_SKIN = np.array([[189, 208, 241], [150, 180, 224], [112, 150, 198], [80, 112, 160],
                  [55, 80, 120], [165, 195, 234]], float)
_HAIR = np.array([[25, 25, 30], [30, 50, 80], [40, 80, 130], [70, 130, 180],
                  [150, 150, 150], [20, 30, 45]], float)
_SHIRT = np.array([[40, 40, 210], [200, 120, 30], [40, 170, 60], [30, 200, 230],
                   [160, 60, 150], [235, 235, 235], [40, 40, 40], [180, 180, 60],
                   [60, 120, 240], [120, 60, 30], [140, 200, 120], [90, 90, 200]], float)
_TROUSERS = np.array([[90, 50, 30], [40, 40, 40], [110, 140, 160], [70, 70, 70],
                      [140, 100, 60], [60, 80, 60], [200, 200, 200], [40, 30, 90]], float)
_SHOES = np.array([[235, 235, 235], [30, 30, 30], [40, 60, 100], [60, 60, 200]], float)


# --- body mesh --------------------------------------------------------------------------

@dataclass(frozen=True)
class BodyRenderMesh:
    """A decimated body mesh for rendering.

    Attributes:
        vertex_ids: (Vr,) int64 model vertices kept (their skinning is exact).
        faces: (Fr, 3) int64 triangles into ``vertex_ids``, counter-clockwise outwards.
        face_part: (Fr,) int64 index into ``PARTS`` of each face.
    """

    vertex_ids: np.ndarray
    faces: np.ndarray
    face_part: np.ndarray


def vertex_parts(model) -> np.ndarray:
    """(V,) int64 index into ``PARTS`` of every model vertex (dominant skinning joint; the
    top and back of the head are hair)."""
    v = np.asarray(model.v_template, float)
    dom = np.asarray(model.weights).argmax(1)
    part = np.array([PARTS.index(_JOINT_PART[j]) for j in range(24)])[dom]
    head = model.rest_joints(np.zeros(model.num_betas))[_HEAD_JOINT]
    # rest pose: y up, z forward (SMPL's canonical frame)
    on_head = dom == _HEAD_JOINT
    up = v[:, 1] - head[1]
    hair = on_head & ((up > _HAIR_ABOVE_M)
                      | ((v[:, 2] - head[2] < _HAIR_BEHIND_M) & (up > -_HAIR_EAR_BELOW_M)))
    part[hair] = PARTS.index("hair")
    return part.astype(np.int64)


def decimate_body_mesh(model, cell_m: float = 0.03) -> BodyRenderMesh:
    """Vertex clustering of the rest mesh: one vertex per ``cell_m`` cube and limb group
    (the member nearest the cell's centroid), faces re-indexed, degenerate and duplicate
    faces dropped."""
    v = np.asarray(model.v_template, float)
    dom = np.asarray(model.weights).argmax(1)
    group = np.asarray(_JOINT_GROUP)[dom]
    cell = np.floor(v / cell_m).astype(np.int64)
    key = np.column_stack([cell, group])
    _, label = np.unique(key, axis=0, return_inverse=True)
    label = label.ravel()
    n = int(label.max()) + 1
    count = np.bincount(label, minlength=n)
    centroid = np.stack([np.bincount(label, v[:, a], n) for a in range(3)], 1) / count[:, None]
    dist = np.linalg.norm(v - centroid[label], axis=1)
    order = np.lexsort((dist, label))
    first = np.ones(len(order), bool)
    first[1:] = label[order[1:]] != label[order[:-1]]
    rep = order[first]                                 # (n,) representative of each label
    f = label[np.asarray(model.faces, np.int64)]
    ok = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    f = f[ok]
    _, keep = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
    f = f[np.sort(keep)]
    vp = vertex_parts(model)[rep][f]                   # (Fr, 3)
    part = np.where(vp[:, 1] == vp[:, 2], vp[:, 1], vp[:, 0])
    return BodyRenderMesh(rep.astype(np.int64), f.astype(np.int64), part.astype(np.int64))


def pose_mesh(model, mesh: BodyRenderMesh, theta: np.ndarray, beta: np.ndarray,
              trans: np.ndarray) -> np.ndarray:
    """(T, Vr, 3) world positions of the kept vertices, exact linear blend skinning.

    Args:
        theta: (T, 24, 3) axis-angle; beta: (B,) shape; trans: (T, 3) metres.
    """
    ids = mesh.vertex_ids
    if model.posedirs is not None and np.any(model.posedirs):
        out = model.forward(theta, beta, trans, return_vertices=True)
        return out.vertices[:, ids]
    out = model.forward(theta, beta, trans, return_vertices=False)
    G = out.joint_transforms                               # (T, J, 4, 4)
    R = G[..., :3, :3]
    c = G[..., :3, 3] - np.einsum("tjab,jb->tja", R, model.rest_joints(beta))
    A = np.concatenate([R.reshape(*R.shape[:2], 9), c], -1)  # (T, J, 12)
    W = np.asarray(model.weights)[ids]                     # (Vr, J)
    M = np.einsum("vj,tjk->tvk", W, A)                     # (T, Vr, 12)
    v = model.shaped_vertices(beta)[ids]                   # (Vr, 3)
    Rb = M[..., :9].reshape(*M.shape[:2], 3, 3)
    return np.einsum("tvab,vb->tva", Rb, v) + M[..., 9:]


@dataclass(frozen=True)
class Outfit:
    """One person's colours.

    Attributes:
        part_bgr: (len(PARTS), 3) float albedo of each body part, BGR 0-255.
    """

    part_bgr: np.ndarray

    def face_albedo(self, mesh: BodyRenderMesh) -> np.ndarray:
        """(Fr, 3) albedo per face."""
        return self.part_bgr[mesh.face_part]


def random_outfit(rng: np.random.Generator) -> Outfit:
    """A skin tone, hair, shirt (long or short sleeves), trousers or shorts and shoes."""
    skin, hair = _SKIN[rng.integers(len(_SKIN))], _HAIR[rng.integers(len(_HAIR))]
    shirt = _SHIRT[rng.integers(len(_SHIRT))]
    legs = _TROUSERS[rng.integers(len(_TROUSERS))]
    shoes = _SHOES[rng.integers(len(_SHOES))]
    def jitter(c: np.ndarray) -> np.ndarray:
        return np.clip(c * rng.uniform(0.9, 1.1, 3), 0, 255)

    colours = {"skin": skin, "hair": hair, "torso": jitter(shirt), "upper_arm": jitter(shirt),
               "forearm": skin if rng.random() < 0.4 else jitter(shirt),
               "hips": jitter(legs), "thigh": jitter(legs),
               "shin": skin if rng.random() < 0.25 else jitter(legs), "foot": shoes}
    return Outfit(np.array([colours[p] for p in PARTS], float))


# --- the world around the people --------------------------------------------------------

@dataclass(frozen=True)
class Backdrop:
    """Ground texture, sky and skyline of a scene.

    Attributes:
        ground_near, ground_far: (H, W, 3) uint8 BGR textures of the ground rectangle, at
            ``texel_m`` and ``far_scale`` times coarser.
        origin_xy_m: (2,) world position of texel (0, 0)'s centre.
        texel_m: ground metres per texel of ``ground_near``.
        far_scale: texel size ratio of the far texture.
        skyline_rad: (A,) elevation of the skyline at A azimuths over [-pi, pi).
        border_bgr: (3,) ground colour outside the textures.
    """

    ground_near: np.ndarray
    ground_far: np.ndarray
    origin_xy_m: np.ndarray
    texel_m: float
    far_scale: int
    skyline_rad: np.ndarray
    border_bgr: np.ndarray


_GRASS_BGR = np.array([60, 130, 95], float)
_COURT_BGR = np.array([85, 105, 150], float)
_LINE_BGR = np.array([225, 230, 235], float)
_SKY_HORIZON_BGR = np.array([230, 215, 200], np.float32)
_SKY_ZENITH_BGR = np.array([205, 140, 80], np.float32)
_TREES_BGR = np.array([50, 80, 60], np.float32)
_HAZE_BGR = np.array([205, 200, 195], np.float32)
_HAZE_M = 180.0
_FAR_FROM_M, _FAR_OVER_M = 10.0, 15.0
_BG_STEP = 4


def _noise(rng: np.random.Generator, shape: tuple[int, int], scales: tuple[int, ...]
           ) -> np.ndarray:
    """(H, W) float32 smooth noise in about [-1, 1]: octaves of upsampled uniform noise."""
    out = np.zeros(shape, np.float32)
    for k, s in enumerate(scales):
        small = rng.uniform(-1, 1, (max(2, shape[0] // s), max(2, shape[1] // s)))
        out += cv2.resize((small / (k + 1)).astype(np.float32), shape[::-1],
                          interpolation=cv2.INTER_LINEAR)
    out *= 1.0 / sum(1 / (k + 1) for k in range(len(scales)))
    return out


def make_backdrop(area_center_m, area_size_m, rng: np.random.Generator, *,
                  margin_m: float = 30.0, texel_m: float = 0.025, far_scale: int = 8
                  ) -> Backdrop:
    """A sports court (lines around the people's area) on grass, a skyline of trees.

    Args:
        area_center_m, area_size_m: (2,) the people's area (world x, y), metres.
        margin_m: textured ground beyond the area (and around the LiDAR at the origin).
    """
    c, s = np.asarray(area_center_m, float), np.asarray(area_size_m, float)
    lo = np.minimum(c - s / 2, 0.0) - margin_m
    hi = np.maximum(c + s / 2, 0.0) + margin_m
    far = far_scale * texel_m
    cols, rows = (np.ceil((hi - lo) / far).astype(int) * far_scale)
    shade = 1.0 + 0.22 * _noise(rng, (rows, cols), (512, 96, 24, 6))
    shade += rng.normal(0.0, 0.05, (rows, cols)).astype(np.float32)
    img = np.empty((rows, cols, 3), np.float32)
    img[:] = _GRASS_BGR.astype(np.float32)

    def texel(xy_m) -> tuple[int, int]:
        return tuple(int(round(q)) for q in (np.asarray(xy_m) - lo) / texel_m)

    court_lo, court_hi = c - s / 2 - 2.0, c + s / 2 + 2.0
    (x0, y0), (x1, y1) = texel(court_lo), texel(court_hi)
    img[y0:y1 + 1, x0:x1 + 1] = _COURT_BGR.astype(np.float32)
    shade[y0:y1 + 1, x0:x1 + 1] = 1.0 + 0.3 * (shade[y0:y1 + 1, x0:x1 + 1] - 1.0)
    img *= shade[..., None]
    # court lines, 8 cm wide: boundary, centre line, centre circle, a key at each end
    lines = np.zeros((rows, cols), np.uint8)
    width = max(1, int(round(0.08 / texel_m)))
    inner_lo, inner_hi = court_lo + 1.0, court_hi - 1.0
    mid = (inner_lo + inner_hi) / 2
    cv2.rectangle(lines, texel(inner_lo), texel(inner_hi), 255, width)
    cv2.line(lines, texel([mid[0], inner_lo[1]]), texel([mid[0], inner_hi[1]]), 255, width)
    cv2.circle(lines, texel(mid), int(round(1.8 / texel_m)), 255, width)
    r_key = int(round(6.0 / texel_m))
    cv2.ellipse(lines, texel([inner_lo[0], mid[1]]), (r_key, r_key), 0, -90, 90, 255, width)
    cv2.ellipse(lines, texel([inner_hi[0], mid[1]]), (r_key, r_key), 0, 90, 270, 255, width)
    on = lines > 0
    img[on] = _LINE_BGR.astype(np.float32)
    near = np.clip(img, 0, 255).astype(np.uint8)
    far_img = cv2.resize(near, (cols // far_scale, rows // far_scale),
                         interpolation=cv2.INTER_AREA)
    az = np.linspace(-np.pi, np.pi, 2048, endpoint=False)
    sky = np.full_like(az, np.deg2rad(3.0))
    for k in (2, 5, 11, 23, 47, 97, 199):
        sky += np.deg2rad(3.0 / np.sqrt(k)) * np.sin(k * az + rng.uniform(0, 2 * np.pi))
    border = np.asarray(far_img.reshape(-1, 3).mean(0), float)
    return Backdrop(near, far_img, lo.astype(float), float(texel_m), int(far_scale),
                    np.maximum(sky, np.deg2rad(0.5)), border)


# --- a frame ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Surface:
    """A triangle mesh to draw.

    Attributes:
        vertices_w: (V, 3) world positions, metres.
        faces: (F, 3) int64, counter-clockwise seen from outside.
        albedo_bgr: (F, 3) float colour of each face, 0-255.
    """

    vertices_w: np.ndarray
    faces: np.ndarray
    albedo_bgr: np.ndarray


def _ground_homography(cTw: np.ndarray, K: np.ndarray, origin_xy_m: np.ndarray,
                       texel_m: float) -> np.ndarray:
    """(3, 3) texel (col, row) -> pixel homography of the ground plane z = 0."""
    S = np.array([[texel_m, 0, origin_xy_m[0]], [0, texel_m, origin_xy_m[1]], [0, 0, 1]])
    G = np.column_stack([cTw[:3, 0], cTw[:3, 1], cTw[:3, 3]])
    return K @ G @ S


def _pixel_rays(A: np.ndarray, width_px: int, height_px: int, step: int
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World ray components (rx, ry, rz), each (H/step, W/step) float32, at the centres of
    ``step`` x ``step`` pixel blocks (``A`` = R K^-1 maps pixels to world rays)."""
    u = ((np.arange(width_px // step, dtype=np.float32) + 0.5) * step - 0.5)[None, :]
    v = ((np.arange(height_px // step, dtype=np.float32) + 0.5) * step - 0.5)[:, None]
    return tuple(A[i, 0] * u + A[i, 1] * v + A[i, 2] for i in range(3))


def _draw_background(img: np.ndarray, wTc: np.ndarray, K: np.ndarray, bd: Backdrop) -> None:
    """Ground (two texture levels, haze), sky and skyline. The smooth terms (sky colour,
    skyline, the blend weights) are computed on blocks of ``_BG_STEP`` pixels and upsampled;
    the horizon (where the ground ends) is exact per pixel."""
    H, W = img.shape[:2]
    cTw = np.linalg.inv(wTc)
    far_tex = bd.texel_m * bd.far_scale
    kw = {"flags": cv2.INTER_LINEAR, "borderMode": cv2.BORDER_CONSTANT,
          "borderValue": tuple(float(c) for c in bd.border_bgr)}
    near = cv2.warpPerspective(bd.ground_near, _ground_homography(cTw, K, bd.origin_xy_m,
                                                                  bd.texel_m), (W, H), **kw)
    far = cv2.warpPerspective(bd.ground_far, _ground_homography(cTw, K, bd.origin_xy_m,
                                                                far_tex), (W, H), **kw)
    A = (wTc[:3, :3] @ np.linalg.inv(K)).astype(np.float32)   # pixel -> world ray
    rx, ry, rz = _pixel_rays(A, W, H, _BG_STEP)
    horiz = np.sqrt(rx * rx + ry * ry)
    eye_z = float(wTc[2, 3])
    dist = eye_z * np.sqrt(horiz * horiz + rz * rz) / np.maximum(-rz, 1e-6)
    w_far = np.clip((dist - _FAR_FROM_M) / _FAR_OVER_M, 0, 1)
    haze = 1.0 - np.exp(-dist / _HAZE_M)
    el = np.arctan2(rz, horiz)
    az = np.arctan2(ry, rx)
    idx = ((az + np.pi) / (2 * np.pi) * len(bd.skyline_rad)).astype(np.int32)
    sky_el = bd.skyline_rad[np.clip(idx, 0, len(bd.skyline_rad) - 1)]
    t = (np.clip(el / 0.6, 0, 1) ** 0.7)[..., None]
    sky = _SKY_HORIZON_BGR * (1 - t) + _SKY_ZENITH_BGR * t
    shade = (0.8 + 0.2 * np.clip(el / np.maximum(sky_el, 1e-3), 0, 1))[..., None]
    trees = _TREES_BGR * shade * 0.75 + _HAZE_BGR * 0.25
    above = np.where((el < sky_el)[..., None], trees, sky)
    def up(a: np.ndarray) -> np.ndarray:
        return cv2.resize(a, (W, H), interpolation=cv2.INTER_LINEAR)

    w_far, haze = up(w_far.astype(np.float32)), up(haze.astype(np.float32))
    above = up(np.clip(above, 0, 255).astype(np.uint8))
    g = cv2.blendLinear(near, far, 1.0 - w_far, w_far)
    g = cv2.blendLinear(g, np.broadcast_to(_HAZE_BGR.astype(np.uint8), g.shape).copy(),
                        1.0 - haze, haze)
    # the horizon, per pixel and anti-aliased: rz is linear in the pixel
    u = np.arange(W, dtype=np.float32)[None, :]
    v = np.arange(H, dtype=np.float32)[:, None]
    rz_full = A[2, 0] * u + A[2, 1] * v + A[2, 2]
    per_px = max(float(np.hypot(A[2, 0], A[2, 1])), 1e-9)
    w_ground = np.clip(0.5 - rz_full / per_px, 0, 1).astype(np.float32)
    img[:] = cv2.blendLinear(g, above, w_ground, 1.0 - w_ground)


def _draw_shadows(img: np.ndarray, cTw: np.ndarray, K: np.ndarray,
                  centers_xy_m: np.ndarray, radius_m: float) -> None:
    """Soft dark discs on the ground under each person (blurred in their bounding box)."""
    H, W = img.shape[:2]
    ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    ring = np.stack([np.cos(ang), np.sin(ang)], 1) * radius_m
    polys = []
    for cxy in centers_xy_m:
        p = np.column_stack([cxy + ring, np.zeros(len(ring))])
        pc = p @ cTw[:3, :3].T + cTw[:3, 3]
        if np.any(pc[:, 2] < _NEAR_M):
            continue
        uv = pc[:, :2] / pc[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
        if uv[:, 0].max() < 0 or uv[:, 0].min() >= W or uv[:, 1].max() < 0 \
                or uv[:, 1].min() >= H:
            continue
        polys.append(uv)
    if not polys:
        return
    sigma = max(1.0, 0.004 * W)
    pad = int(np.ceil(3 * sigma))
    allp = np.concatenate(polys)
    x0, y0 = np.maximum(np.floor(allp.min(0)).astype(int) - pad, 0)
    x1, y1 = np.minimum(np.ceil(allp.max(0)).astype(int) + pad + 1, [W, H])
    mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
    for uv in polys:
        pts = np.round((uv - [x0, y0]) * (1 << _SUBPIXEL_BITS)).astype(np.int32)
        cv2.fillConvexPoly(mask, pts, 255, cv2.LINE_8, _SUBPIXEL_BITS)
    mask = cv2.GaussianBlur(mask, (0, 0), sigma)
    dark = 1.0 - 0.45 / 255.0 * mask.astype(np.float32)[..., None]
    roi = img[y0:y1, x0:x1]
    roi[:] = (roi * dark).astype(np.uint8)


def render_view(wTc: np.ndarray, K: np.ndarray, width_px: int, height_px: int,
                backdrop: Backdrop, surfaces: list[Surface],
                shadow_xy_m: np.ndarray | None = None, shadow_radius_m: float = 0.35
                ) -> np.ndarray:
    """One image of the scene.

    Args:
        wTc: (4, 4) camera-to-world pose (OpenCV axes).
        K: (3, 3) pinhole matrix of the image to draw (distortion not drawn).
        width_px, height_px: image size.
        backdrop: ground, sky and skyline.
        surfaces: meshes to draw (people, clutter).
        shadow_xy_m: (P, 2) ground points to put a soft shadow under.
    Returns:
        (H, W, 3) uint8 BGR image.
    """
    img = np.empty((height_px, width_px, 3), np.uint8)
    _draw_background(img, wTc, K, backdrop)
    cTw = np.linalg.inv(wTc)
    if shadow_xy_m is not None:
        _draw_shadows(img, cTw, K, np.asarray(shadow_xy_m, float).reshape(-1, 2),
                      shadow_radius_m)
    tris_c, albedo, normals = [], [], []
    for s in surfaces:
        pc = s.vertices_w @ cTw[:3, :3].T + cTw[:3, 3]
        t = pc[s.faces]                                       # (F, 3, 3)
        n_c = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        keep = (t[:, :, 2].min(1) > _NEAR_M) & (np.sum(n_c * t[:, 0], 1) < 0)
        if not np.any(keep):
            continue
        tris_c.append(t[keep])
        albedo.append(s.albedo_bgr[keep])
        normals.append(n_c[keep])
    if not tris_c:
        return img
    t = np.concatenate(tris_c)
    n_w = np.concatenate(normals) @ cTw[:3, :3]                # camera -> world directions
    n_w /= np.maximum(np.linalg.norm(n_w, axis=1, keepdims=True), 1e-12)
    lam = (_AMBIENT + (1 - _AMBIENT - _SKY_FILL) * np.clip(n_w @ _SUN_W, 0, 1)
           + _SKY_FILL * (0.5 + 0.5 * n_w[:, 2]))
    colour = np.clip(np.concatenate(albedo) * lam[:, None], 0, 255)
    uv = t[..., :2] / t[..., 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]  # (F, 3, 2)
    inside = ((uv[..., 0].max(1) >= 0) & (uv[..., 0].min(1) < width_px)
              & (uv[..., 1].max(1) >= 0) & (uv[..., 1].min(1) < height_px))
    order = np.argsort(-t[:, :, 2].mean(1)[inside], kind="stable")
    lim = 4.0 * max(width_px, height_px)                      # cv2's fixed-point range
    uv = np.clip(uv[inside][order], -lim, lim)
    pts = np.round(uv * (1 << _SUBPIXEL_BITS)).astype(np.int32)
    cols = colour[inside][order].astype(np.int32).tolist()
    fill = cv2.fillConvexPoly
    for p, c in zip(pts, cols):
        fill(img, p, c, cv2.LINE_8, _SUBPIXEL_BITS)
    return img
