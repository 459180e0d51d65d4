"""Procedural stereo pairs with exact ground truth, for training and a fixed held-out set.

A scene is a stack of planar layers in left-camera coordinates: a slanted background plane and
foreground shapes (ellipses, polygons, rectangles, thin bars), each with its own disparity plane
d(x, y) = a + b x + c y and texture (multi-scale 1/f noise, stripes, checkers, flat colour, and
patches of photographs when a `TexturePool` is given).
Both views are rendered by exact inverse warping of each plane (a right pixel x_r sees the left
coordinate x_l = (x_r + a + c y) / (1 - b)) with a per-pixel z-buffer on disparity, so the
left disparity is exact. Photometric asymmetry (gain, bias, gamma), noise and blur are added to
the views independently. Everything is deterministic in `seed`. Opt-in scene features (curved
surfaces, crowds, thin structures, disparity jumps, flat and repetitive textures, misalignment,
unequal blur/exposure, scaling) are chosen by a `SceneSpec` (see `scenes`).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from . import scenes as sc
from .sample import StereoSample
from .scenes import SceneSpec
from .textures import TexturePool

#: Share of layers textured with a photograph patch when a TexturePool is given.
NATURAL_SHARE = 0.4
#: Seeds >= this are reserved for the held-out set; training draws below it.
HELDOUT_SEED_BASE = 10_000_000


@dataclass
class _Layer:
    a: float
    b: float
    c: float
    mask: np.ndarray          # (H, Wext) bool, in left coordinates
    texture: np.ndarray       # (H, Wext, 3) float32 0..1
    dmap: np.ndarray | None = None   # (H, Wext) disparity of a curved layer (None: the plane a, b, c)


def _noise(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """1/f-like noise in 0..1: octaves of bicubic-upsampled white noise."""
    out = np.zeros((h, w), np.float32)
    beta = rng.uniform(0.3, 1.2)
    for octave in range(int(rng.integers(3, 7))):
        cell = max(2, int(2 ** (octave + rng.uniform(0.5, 2.0))))
        small = rng.random((h // cell + 2, w // cell + 2)).astype(np.float32)
        out += cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC) * cell ** beta   # coarse octaves weigh more
    out -= out.min()
    return out / max(float(out.max()), 1e-6)


def _pattern(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Stripes or checkers at a random orientation and period, softened a little."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    theta = rng.uniform(0, np.pi)
    period = rng.uniform(3, 40)
    u = (xx * np.cos(theta) + yy * np.sin(theta)) / period
    if rng.random() < 0.5:
        p = (np.floor(u) % 2).astype(np.float32)
    else:
        v = (-xx * np.sin(theta) + yy * np.cos(theta)) / period
        p = ((np.floor(u) + np.floor(v)) % 2).astype(np.float32)
    return cv2.GaussianBlur(p, (0, 0), rng.uniform(0.3, 1.2))


def _texture(rng: np.random.Generator, h: int, w: int, pool: TexturePool | None) -> np.ndarray:
    if pool is not None and rng.random() < NATURAL_SHARE:     # no extra draw without a pool
        return np.clip(pool.patch(rng, h, w) * rng.uniform(0.6, 1.1, 3).astype(np.float32), 0, 1)
    kind = rng.choice(4, p=[0.55, 0.2, 0.1, 0.15])
    c0, c1 = rng.random(3), rng.random(3)
    if kind == 0:
        n = _noise(rng, h, w)
    elif kind == 1:
        n = _pattern(rng, h, w)
    elif kind == 2:                                   # nearly textureless
        n = 0.5 + 0.03 * (_noise(rng, h, w) - 0.5)
    else:                                             # pattern modulated by noise
        n = 0.5 * _pattern(rng, h, w) + 0.5 * _noise(rng, h, w)
    tex = c0 + (c1 - c0) * n[..., None]
    tex += 0.15 * (_noise(rng, h, w)[..., None] - 0.5) * rng.random(3)
    return np.clip(tex, 0, 1).astype(np.float32)


def _shape_mask(rng: np.random.Generator, h: int, w: int, wext: int) -> np.ndarray:
    mask = np.zeros((h, wext), np.uint8)
    cx, cy = rng.uniform(0, w + (wext - w) * 0.5), rng.uniform(0, h)
    size = rng.uniform(0.05, 0.45) * min(h, w)
    kind = rng.choice(4, p=[0.35, 0.3, 0.15, 0.2])
    if kind == 0:
        cv2.ellipse(mask, (int(cx), int(cy)), (int(size), int(size * rng.uniform(0.3, 1.0))),
                    rng.uniform(0, 180), 0, 360, 1, -1)
    elif kind == 1:
        n = int(rng.integers(3, 9))
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
        rad = size * rng.uniform(0.4, 1.0, n)
        pts = np.stack([cx + rad * np.cos(ang), cy + rad * np.sin(ang)], 1).astype(np.int32)
        cv2.fillPoly(mask, [pts], 1)
    elif kind == 2:
        x0, y0 = int(cx - size), int(cy - size * 0.6)
        cv2.rectangle(mask, (x0, y0), (int(cx + size), int(cy + size * 0.6)), 1, -1)
    else:                                             # thin structure
        ang = rng.uniform(0, np.pi)
        length = size * 2.5
        p0 = (int(cx - length * np.cos(ang)), int(cy - length * np.sin(ang)))
        p1 = (int(cx + length * np.cos(ang)), int(cy + length * np.sin(ang)))
        cv2.line(mask, p0, p1, 1, int(rng.integers(1, 6)))
    return mask.astype(bool)


def _disp_at(layer: _Layer, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    return layer.a + layer.b * xs + layer.c * ys if layer.dmap is None else layer.dmap[ys, xs]


def _plane_layer(rng: np.random.Generator, mask: np.ndarray, d_c: float, bg: _Layer, texture) -> _Layer:
    """A slanted plane through disparity d_c at the mask's centre, kept in front of the background."""
    ys, xs = np.nonzero(mask)
    b, c = rng.uniform(-0.15, 0.15), rng.uniform(-0.15, 0.15)
    b = float(np.clip(b, -0.2, 0.2))
    xc, yc = xs.mean(), ys.mean()
    a = d_c - b * xc - c * yc
    gap = (a + b * xs + c * ys - _disp_at(bg, xs, ys)).min()
    if gap < 0.5:                                               # keep every shape in front of the background
        a += 0.5 - gap
    return _Layer(float(a), float(b), float(c), mask, texture(rng))


def _local_texture(rng: np.random.Generator, mask: np.ndarray, pool: TexturePool | None) -> np.ndarray:
    """A texture drawn only over the mask's bounding box (+2 px), for the many small feature layers."""
    ys, xs = np.nonzero(mask)
    y0, y1 = max(ys.min() - 2, 0), min(ys.max() + 3, mask.shape[0])
    x0, x1 = max(xs.min() - 2, 0), min(xs.max() + 3, mask.shape[1])
    tex = np.zeros((*mask.shape, 3), np.float32)
    tex[y0:y1, x0:x1] = _texture(rng, y1 - y0, x1 - x0, pool)
    return tex


def _curve(frng: np.random.Generator, layer: _Layer, bg: _Layer, amp: float, cap: float) -> None:
    """Bend a planar shape layer into a smooth surface, still in front of the background and below cap."""
    h, wext = layer.mask.shape
    ys, xs = np.nonzero(layer.mask)
    yy, xx = np.arange(h)[:, None], np.arange(wext)[None]
    dmap = layer.a + layer.b * xx + layer.c * yy + sc.curved_field(frng, h, wext, amp, xs.mean(), ys.mean())
    dmap += max(0.0, 0.5 - float((dmap[ys, xs] - _disp_at(bg, xs, ys)).min()))
    layer.dmap = dmap - max(0.0, float(dmap[ys, xs].max()) - cap)


def _make_layers(rng: np.random.Generator, h: int, w: int, max_disp: float, pool: TexturePool | None,
                 spec: SceneSpec = SceneSpec(), frng: np.random.Generator | None = None
                 ) -> tuple[list[_Layer], int]:
    scale = max_disp * rng.uniform(0.15, 1.0) ** 1.5            # favour smaller disparity ranges
    jump_top = max_disp * frng.uniform(0.55, 0.9) if "jumps" in spec else 0.0
    margin = int(np.ceil(max(scale * 1.6, jump_top * 1.3))) + 8
    wext = w + margin
    layers = []
    bg_far = rng.uniform(0.0, 0.15) * scale
    b_bg = rng.uniform(-0.1, 0.1) * scale / w
    c_bg = rng.uniform(0.0, 0.35) * scale / h                  # ground-plane-like vertical slant
    bg = _Layer(bg_far - min(0.0, b_bg * wext), b_bg, c_bg, np.ones((h, wext), bool), _texture(rng, h, wext, pool))
    layers.append(bg)
    if "curved" in spec and frng.random() < 0.5:               # a gently curved background, never nearer
        yy, xx = np.arange(h)[:, None], np.arange(wext)[None]
        field = sc.curved_field(frng, h, wext, frng.uniform(0.05, 0.3) * scale, wext / 2, h / 2)
        bg.dmap = bg.a + bg.b * xx + bg.c * yy + field - field.min()
    for _ in range(int(rng.integers(5, 16))):
        mask = _shape_mask(rng, h, w, wext)
        if not mask.any():
            continue
        d_c = rng.uniform(0.2, 1.0) * scale
        if "jumps" in spec and frng.random() < 0.35:           # far in front of the background
            d_c = jump_top * frng.uniform(0.8, 1.0)
        layers.append(_plane_layer(rng, mask, d_c, bg, lambda r: _texture(r, h, wext, pool)))
    if frng is None:
        return layers, wext
    extra = [_shape_mask(frng, h, w, wext) for _ in range(int(frng.integers(20, 46)) if "crowd" in spec else 0)]
    extra += [sc.thin_mask(frng, h, w, wext) for _ in range(int(frng.integers(4, 10)) if "thin" in spec else 0)]
    for mask in (m for m in extra if m.any()):
        d_c = frng.uniform(0.2, 1.0) * scale
        if "jumps" in spec and frng.random() < 0.2:
            d_c = jump_top * frng.uniform(0.8, 1.0)
        layers.append(_plane_layer(frng, mask, d_c, bg, lambda r, m=mask: _local_texture(r, m, pool)))
    for layer in layers[1:]:
        if "curved" in spec and frng.random() < 0.5:
            _curve(frng, layer, bg, frng.uniform(0.1, 0.4) * scale + 1.0, 0.97 * max_disp)
    for layer in layers:
        if "flat" in spec and frng.random() < 0.25:
            layer.texture = sc.flat_texture(frng, h, wext)
        elif "repeat" in spec and frng.random() < 0.25:
            layer.texture = sc.repeat_texture(frng, h, wext)
    return layers, wext


def _extent(layer: _Layer, w: int, right: bool) -> tuple[slice, slice]:
    """The rows and view columns a layer can cover (a box with 2 px to spare), to render only there."""
    rows, cols = np.flatnonzero(layer.mask.any(1)), np.flatnonzero(layer.mask.any(0))
    y0, y1, x0, x1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    if right:
        if layer.dmap is None:
            d = [layer.a + layer.b * x + layer.c * y for x in (x0, x1) for y in (y0, y1)]
        else:
            d = [layer.dmap[y0:y1, x0:x1].min(), layer.dmap[y0:y1, x0:x1].max()]
        x0, x1 = x0 - max(d) - 2, x1 - min(d) + 2
    return slice(y0, y1), slice(int(np.clip(x0, 0, w)), int(np.clip(np.ceil(x1), 0, w)))


def _render(layers: list[_Layer], h: int, w: int, wext: int, right: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Z-buffer render of one view: (image HxWx3 0..1, disparity HxW, layer id HxW)."""
    grid_y, grid_x = np.mgrid[0:h, 0:w].astype(np.float32)
    best = np.full((h, w), -np.inf, np.float32)
    image = np.zeros((h, w, 3), np.float32)
    ids = np.zeros((h, w), np.int32)
    for i, layer in enumerate(layers):
        box = _extent(layer, w, right)
        ys, xs, best_d = grid_y[box], grid_x[box], best[box]
        if layer.dmap is not None:
            x_l = sc.curved_right_coords(layer.dmap[box[0]], w)[:, box[1]] if right else xs.astype(np.float64)
            d = (x_l - xs if right else layer.dmap[box]).astype(np.float32)
        else:
            x_l = (xs + layer.a + layer.c * ys) / (1 - layer.b) if right else xs
            d = layer.a + layer.b * x_l + layer.c * ys
        xi = np.rint(x_l).astype(np.int64)
        inside = (xi >= 0) & (xi < wext)
        covered = np.zeros(xs.shape, bool)
        covered[inside] = layer.mask[ys[inside].astype(np.int64), xi[inside]]
        win = covered & (d > best_d)
        if not win.any():
            continue
        color = cv2.remap(layer.texture, x_l.astype(np.float32), ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        image[box][win] = color[win]
        best_d[win] = d[win]
        ids[box][win] = i
    return image, best, ids


def _photometric(rng: np.random.Generator, img: np.ndarray, enabled: bool) -> np.ndarray:
    if not enabled:
        return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)
    img = img * rng.uniform(0.85, 1.15) * rng.uniform(0.95, 1.05, 3) + rng.uniform(-0.05, 0.05)
    img = np.clip(img, 0, 1) ** rng.uniform(0.85, 1.15)
    if rng.random() < 0.3:
        img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.3, 1.0))
    img = img + rng.normal(0, rng.uniform(0, 0.012), img.shape)
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)


def render_pair(seed: int, height: int, width: int, max_disp: float = 192.0, photometric: bool = True,
                textures: TexturePool | None = None, scenes: SceneSpec | str = "planar") -> StereoSample:
    """One rectified stereo pair with exact left disparity (positive pixels), deterministic in seed.

    `photometric=False` skips the per-view gain/gamma/noise/blur (for exactness checks);
    `textures` lets some layers wear photograph patches (deterministic for a given pool);
    `scenes`: a `SceneSpec` or its spelling, e.g. "planar" (the default), "curved,thin", "all".
    """
    spec = SceneSpec.parse(scenes)
    rng = np.random.default_rng(seed)
    h, w, d_max = height, width, max_disp
    if "scale" in spec:                       # render at size / s, then resize to the asked size
        sx, sy = sc.draw_scale(sc.stream(seed, "scale"))
        h, w = max(16, round(height / sy)), max(16, round(width / sx))
        d_max = max_disp * w / width
    frng = sc.stream(seed, "geometry") if spec.features & set(sc.GEOMETRY) else None
    layers, wext = _make_layers(rng, h, w, d_max, textures, spec, frng)
    left, disp, left_ids = _render(layers, h, w, wext, right=False)
    right, _, right_ids = _render(layers, h, w, wext, right=True)
    shade = np.linspace(rng.uniform(0.8, 1.0), rng.uniform(0.8, 1.0), h, dtype=np.float32)[:, None, None]
    left, right = left * shade, right * shade
    x_r = np.rint(np.arange(w)[None, :] - disp).astype(np.int64)
    seen = (x_r >= 0)
    rows = np.broadcast_to(np.arange(h)[:, None], disp.shape)
    noc = np.zeros_like(seen)
    noc[seen] = right_ids[rows[seen], x_r[seen]] == left_ids[seen]
    valid = (disp >= 0) & (disp < d_max)
    if "scale" in spec:
        (left, right), disp, (valid, noc) = sc.rescale([left, right], disp, [valid, noc], left_ids, height, width)
        valid &= (disp >= 0) & (disp < max_disp)
    if "misalign" in spec:
        right = sc.misalign(sc.stream(seed, "misalign"), right)[0]
    if "blur" in spec:
        crng = sc.stream(seed, "blur")
        left, right = sc.camera_colour(crng, left), sc.camera_colour(crng, right)
    return StereoSample(left=_photometric(rng, left, photometric), right=_photometric(rng, right, photometric),
                        disp=disp.astype(np.float32), valid=valid, noc=noc & valid, name=f"synthetic-{seed}")


def heldout_set(n: int = 16, height: int = 256, width: int = 512, max_disp: float = 192.0) -> list[StereoSample]:
    """The fixed held-out synthetic set (seeds never drawn in training)."""
    return [render_pair(HELDOUT_SEED_BASE + i, height, width, max_disp) for i in range(n)]
