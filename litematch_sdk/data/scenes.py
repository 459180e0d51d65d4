"""Opt-in scene features for the procedural pairs (`synthetic.render_pair(..., scenes=SPEC)`).

Each feature is selectable on its own so it can be A/B'd; "planar" (no feature) is the original
generator, unchanged. Geometry features draw from one extra random stream and camera features from
one stream each, so the planar stream, and with it a camera-only render's scene, stays as before.
The camera ranges follow RAFT-Stereo's / Selective-IGEV's augmentor: scale 2**U(-0.2, 0.4),
independent x/y stretch 2**U(-0.2, 0.2) with probability 0.8, asymmetric colour per view.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Geometry / texture features (they change the layers) and camera features (they change the views).
GEOMETRY = ("curved", "crowd", "thin", "jumps", "flat", "repeat")
CAMERA = ("misalign", "blur", "scale")
FEATURES = GEOMETRY + CAMERA
PRESETS = {"planar": (), "geometry": GEOMETRY, "camera": CAMERA, "all": FEATURES}
#: Largest |dd/dx| of a curved layer's non-planar part (with the plane's <= 0.2 it stays < 1).
MAX_CURVE_SLOPE = 0.45


@dataclass(frozen=True)
class SceneSpec:
    """A set of scene features; `str()` gives the canonical spelling ("planar" when empty)."""

    features: frozenset[str] = frozenset()

    @classmethod
    def parse(cls, text: str | SceneSpec | None) -> SceneSpec:
        """"planar", a preset (geometry, camera, all) or a comma list of features and presets."""
        if isinstance(text, SceneSpec):
            return text
        names: set[str] = set()
        for part in (text or "planar").split(","):
            part = part.strip().lower()
            if part in PRESETS:
                names.update(PRESETS[part])
            elif part in FEATURES:
                names.add(part)
            else:
                raise ValueError(f"unknown scene feature {part!r}; valid: {', '.join((*PRESETS, *FEATURES))}")
        return cls(frozenset(names))

    def __contains__(self, name: str) -> bool:
        return name in self.features

    def __str__(self) -> str:
        return ",".join(f for f in FEATURES if f in self.features) or "planar"


def stream(seed: int, name: str) -> np.random.Generator:
    """The random stream of feature `name` ("geometry" for all geometry features) for pair `seed`."""
    key = 0 if name == "geometry" else 1 + CAMERA.index(name)
    return np.random.default_rng([seed, 7919, key])


def curved_field(rng: np.random.Generator, h: int, wext: int, amp: float, cx: float, cy: float) -> np.ndarray:
    """A smooth non-planar disparity offset (H, Wext) float64 of peak |amp|: a quadric about
    (cx, cy) or a low-frequency height field, scaled so |dd/dx| <= MAX_CURVE_SLOPE."""
    if rng.random() < 0.5:
        u, v = (np.arange(wext)[None] - cx) / (0.5 * h), (np.arange(h)[:, None] - cy) / (0.5 * h)
        q = rng.uniform(-1, 1, 3)
        f = q[0] * u * u + q[1] * v * v + q[2] * u * v
    else:
        cell = rng.uniform(12, 48)
        small = rng.standard_normal((int(h / cell) + 3, int(wext / cell) + 3))
        f = cv2.resize(small, (wext, h), interpolation=cv2.INTER_CUBIC).astype(np.float64)
    f -= f.mean()
    f *= amp / max(float(np.abs(f).max()), 1e-9)
    slope = float(np.abs(np.diff(f, axis=1)).max()) if wext > 1 else 0.0
    return f * min(1.0, MAX_CURVE_SLOPE / max(slope, 1e-9))


def curved_right_coords(dmap: np.ndarray, width: int) -> np.ndarray:
    """Left x seen by each right pixel of a surface with left disparity `dmap` (H, Wext), linear in x
    between pixels: x_r = x_l - d(x_l) is inverted row by row (exact; monotonic as dd/dx < 1).
    Right pixels the surface does not reach get -2 (outside every mask)."""
    h, wext = dmap.shape
    x_l = np.arange(wext, dtype=np.float64)
    x_r = np.arange(width, dtype=np.float64)
    return np.stack([np.interp(x_r, x_l - dmap[y], x_l, left=-2.0, right=-2.0) for y in range(h)])


def thin_mask(rng: np.random.Generator, h: int, w: int, wext: int) -> np.ndarray:
    """A 1-3 px structure: a wire, spokes, parallel slats or a fence grid (bool (H, Wext))."""
    mask = np.zeros((h, wext), np.uint8)
    cx, cy = rng.uniform(0, w + (wext - w) * 0.5), rng.uniform(0, h)
    size = rng.uniform(0.15, 0.6) * min(h, w)
    thick = int(rng.integers(1, 3))
    kind = rng.choice(4)
    ang = rng.uniform(0, np.pi)
    if kind == 0:                                     # wire: a long, gently bent polyline
        t = np.linspace(-1, 1, 8)[:, None]
        bend = rng.uniform(-0.15, 0.15) * size * (1 - t ** 2)
        pts = np.hstack([cx + 2 * size * t * np.cos(ang) - bend * np.sin(ang),
                         cy + 2 * size * t * np.sin(ang) + bend * np.cos(ang)])
        cv2.polylines(mask, [pts.astype(np.int32)], False, 1, thick)
    elif kind == 1:                                   # spokes from a hub
        for a in ang + np.linspace(0, 2 * np.pi, int(rng.integers(4, 13)), endpoint=False):
            cv2.line(mask, (int(cx), int(cy)), (int(cx + size * np.cos(a)), int(cy + size * np.sin(a))), 1, thick)
    else:                                             # slats (one family) or a fence grid (two)
        gap = rng.uniform(4, 14)
        for fam in range(1 if kind == 2 else 2):
            a = ang + fam * np.pi / 2
            d, n = np.array([np.cos(a), np.sin(a)]), np.array([-np.sin(a), np.cos(a)])
            for k in np.arange(-size, size, gap):
                p0, p1 = np.array([cx, cy]) + k * n - size * d, np.array([cx, cy]) + k * n + size * d
                cv2.line(mask, tuple(p0.astype(int)), tuple(p1.astype(int)), 1, thick)
    return mask.astype(bool)


def flat_texture(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Nearly textureless: one colour with a faint smooth gradient (about 1 % of full scale)."""
    gx, gy = rng.uniform(-0.01, 0.01, 2)
    grad = np.arange(w, dtype=np.float32)[None] * (gx / w) + np.arange(h, dtype=np.float32)[:, None] * (gy / h)
    tex = rng.uniform(0.1, 0.9, 3).astype(np.float32) + grad[..., None]
    return np.clip(tex, 0, 1).astype(np.float32)


def repeat_texture(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """An exactly periodic texture: a random 4-24 px tile repeated, periodic in x (and often y)."""
    px, py = int(rng.integers(4, 25)), int(rng.integers(4, 25))
    tile = cv2.resize(rng.random((max(1, py // 3), max(1, px // 3), 3)).astype(np.float32), (px, py),
                      interpolation=cv2.INTER_NEAREST if rng.random() < 0.5 else cv2.INTER_LINEAR)
    if rng.random() < 0.4:                            # stripes: periodic in x only
        tile = np.repeat(tile[:1], py, axis=0)
    tex = np.ascontiguousarray(np.tile(tile, (h // py + 1, w // px + 1, 1))[:h, :w])
    return cv2.GaussianBlur(tex, (0, 0), rng.uniform(0.5, 1.0))      # softened, still periodic


def draw_scale(rng: np.random.Generator) -> tuple[float, float]:
    """(sx, sy): 2**U(-0.2, 0.4), each axis stretched by 2**U(-0.2, 0.2) with probability 0.8."""
    s = 2 ** rng.uniform(-0.2, 0.4)
    if rng.random() < 0.8:
        return s * 2 ** rng.uniform(-0.2, 0.2), s * 2 ** rng.uniform(-0.2, 0.2)
    return s, s


def rescale(views: list[np.ndarray], disp: np.ndarray, masks: list[np.ndarray], ids: np.ndarray,
            height: int, width: int) -> tuple[list[np.ndarray], np.ndarray, list[np.ndarray]]:
    """Resize views, disparity (times the x factor) and masks to (height, width) by bilinear
    sampling at the output pixel centres; a mask keeps only pixels whose four source pixels lie on
    one layer (`ids`) and are all set, where the bilinear disparity of a plane is exact."""
    h0, w0 = disp.shape
    sx, sy = width / w0, height / h0
    mx, my = np.meshgrid((np.arange(width) + 0.5) / sx - 0.5, (np.arange(height) + 0.5) / sy - 0.5)
    views = [cv2.remap(v, mx.astype(np.float32), my.astype(np.float32), cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_REPLICATE) for v in views]
    x0, y0 = np.floor(mx).astype(np.int64), np.floor(my).astype(np.int64)
    inside = (x0 >= 0) & (y0 >= 0) & (x0 + 1 < w0) & (y0 + 1 < h0)
    x0, y0 = np.clip(x0, 0, w0 - 2), np.clip(y0, 0, h0 - 2)
    fx, fy = mx - x0, my - y0
    corners = [(y0, x0), (y0, x0 + 1), (y0 + 1, x0), (y0 + 1, x0 + 1)]
    weights = [(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy]
    out = sum(wt * disp[c].astype(np.float64) for wt, c in zip(weights, corners)) * sx
    same = inside & np.logical_and.reduce([ids[c] == ids[corners[0]] for c in corners[1:]])
    masks = [same & np.logical_and.reduce([m[c] for c in corners]) for m in masks]
    return views, out.astype(np.float32), masks


def misalign(rng: np.random.Generator, img: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Resample `img` at y + dy + tilt * (x - W/2): dy in +-0.4 px and a vertical shear of at most
    +-0.1 px at the sides (a tiny roll without its horizontal part, so x and the GT are unchanged)."""
    h, w = img.shape[:2]
    dy, tilt = rng.uniform(-0.4, 0.4), rng.uniform(-0.1, 0.1) / (w / 2)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    my = (ys + dy + tilt * (xs - w / 2)).astype(np.float32)
    return cv2.remap(img, xs, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE), float(dy), float(tilt)


def camera_colour(rng: np.random.Generator, img: np.ndarray) -> np.ndarray:
    """One view's exposure and optics: gain, contrast and saturation in U(0.6, 1.4) (RAFT-Stereo's
    asymmetric colour jitter), gamma 2**U(-0.3, 0.3) and, half the time, a Gaussian blur of sigma
    up to 1.5 px."""
    img = img * rng.uniform(0.6, 1.4)
    img = img.mean() + (img - img.mean()) * rng.uniform(0.6, 1.4)
    grey = img.mean(-1, keepdims=True)
    img = np.clip(grey + (img - grey) * rng.uniform(0.6, 1.4), 0, 1) ** (2 ** rng.uniform(-0.3, 0.3))
    if rng.random() < 0.5:
        img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.3, 1.5))
    return img.astype(np.float32)
