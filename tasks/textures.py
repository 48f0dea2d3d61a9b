"""Procedural textures: patterns with corners and blobs, so a point tracker has features.

Every function returns an (S,S,4) uint8 RGBA image, deterministic in ``seed``.
``textured_material(...)`` wraps one into a SAPIEN ``RenderMaterial``.
"""

from __future__ import annotations

import functools

import numpy as np


def _cached(fn):
    """Memoise a texture function (textures are rebuilt on every env reconfiguration)."""
    @functools.lru_cache(maxsize=64)
    def inner(*args, **kwargs):
        out = fn(*args, **kwargs)
        out.setflags(write=False)
        return out

    def to_key(v):
        return tuple(float(x) for x in v) if isinstance(v, (list, tuple, np.ndarray)) else v

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        return inner(*[to_key(a) for a in args], **{k: to_key(v) for k, v in kwargs.items()})
    return wrapper


def _smooth_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """(size,size) value noise in [0,1]: a random (cells,cells) grid, bilinearly upsampled (tileable)."""
    grid = rng.random((cells, cells))
    t = np.arange(size) * cells / size
    i0 = np.floor(t).astype(int) % cells
    i1 = (i0 + 1) % cells
    f = t - np.floor(t)
    f = f * f * (3 - 2 * f)
    rows = grid[i0][:, None, :] * (1 - f)[:, None, None] + grid[i1][:, None, :] * f[:, None, None]
    rows = rows[:, 0, :]
    return rows[:, i0] * (1 - f)[None, :] + rows[:, i1] * f[None, :]


@_cached
def speckle_texture(base_rgb, seed: int, size: int = 256, contrast: float = 0.45,
                    dots: int = 160) -> np.ndarray:
    """Base colour modulated by two octaves of noise plus random dark/light dots."""
    rng = np.random.default_rng(seed)
    n = 0.6 * _smooth_noise(rng, size, 8) + 0.4 * _smooth_noise(rng, size, 32)
    shade = 1.0 + contrast * (n - 0.5) * 2
    img = np.clip(np.asarray(base_rgb, float)[None, None, :] * shade[..., None], 0, 1)
    for _ in range(dots):
        cx, cy = rng.integers(0, size, 2)
        r = rng.uniform(1.5, 5.0)
        k = np.arange(-int(r) - 1, int(r) + 2)
        ys, xs = (cy + k) % size, (cx + k) % size  # a local, wrapping patch: the texture tiles
        mask = (k[:, None] ** 2 + k[None, :] ** 2) <= r * r
        patch = img[ys[:, None], xs[None, :]]
        if rng.random() < 0.6:
            patch[mask] = patch[mask] * rng.uniform(0.25, 0.6)
        else:
            patch[mask] = np.clip(patch[mask] + rng.uniform(0.3, 0.6), 0, 1)
        img[ys[:, None], xs[None, :]] = patch
    return _rgba(img)


@_cached
def checker_texture(rgb_a, rgb_b, seed: int, size: int = 256, squares: int = 8) -> np.ndarray:
    """Checkerboard of two colours with noise, for boards and the table."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size] * squares // size
    pick = ((xx + yy) % 2)[..., None]
    img = np.where(pick == 0, np.asarray(rgb_a, float), np.asarray(rgb_b, float))
    img = img * (0.8 + 0.4 * _smooth_noise(rng, size, 16))[..., None]
    return _rgba(np.clip(img, 0, 1))


WOOD_LIGHT, WOOD_DARK = (0.72, 0.52, 0.32), (0.45, 0.29, 0.15)  # the rings' two colours


@_cached
def wood_texture(seed: int, size: int = 256, rings: int = 14) -> np.ndarray:
    """Wood-like rings with grain noise and knots, for the table and the cabinet."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size] / size
    warp = _smooth_noise(rng, size, 6)
    band = 0.5 + 0.5 * np.sin(2 * np.pi * (rings * yy + 3 * warp))
    grain = _smooth_noise(rng, size, 64)
    light, dark = np.array(WOOD_LIGHT), np.array(WOOD_DARK)
    img = dark + (light - dark) * (0.7 * band + 0.3 * grain)[..., None]
    for _ in range(size // 4):  # knots and scratches: corners for a tracker
        cx, cy = rng.integers(0, size, 2)
        r = int(rng.integers(1, 4))
        img[max(cy - r, 0):cy + r, max(cx - r, 0):cx + r] *= rng.uniform(0.5, 0.8)
    return _rgba(np.clip(img, 0, 1))


@_cached
def stripe_texture(rgb_a, rgb_b, seed: int, size: int = 256, stripes: int = 10) -> np.ndarray:
    """Diagonal stripes plus speckle, for the rope (motion along it stays trackable)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size]
    band = (((xx + yy) * stripes // size) % 2)[..., None]
    img = np.where(band == 0, np.asarray(rgb_a, float), np.asarray(rgb_b, float))
    img = img * (0.75 + 0.5 * _smooth_noise(rng, size, 24))[..., None]
    return _rgba(np.clip(img, 0, 1))


def _rgba(img: np.ndarray) -> np.ndarray:
    out = np.empty(img.shape[:2] + (4,), np.uint8)
    out[..., :3] = np.round(img * 255)
    out[..., 3] = 255
    return out


def textured_material(texture: np.ndarray, roughness: float = 0.7, metallic: float = 0.0):
    """A SAPIEN RenderMaterial whose base colour is ``texture`` (S,S,4) uint8."""
    import sapien

    if texture.dtype != np.uint8 or texture.ndim != 3 or texture.shape[2] != 4:
        raise ValueError(f"textured_material: texture must be (S,S,4) uint8, got {texture.shape} {texture.dtype}")
    mat = sapien.render.RenderMaterial(base_color=[1, 1, 1, 1], roughness=roughness, metallic=metallic)
    mat.base_color_texture = sapien.render.RenderTexture2D(texture, "R8G8B8A8Unorm", srgb=True)
    return mat
