"""Procedural textures of the desk scene, written as small PNGs into ``mjcf/assets/``.

The PNGs are committed (the scene hash covers them), and this module is how they were made:
``python -m pemj.world.textures`` rewrites them bit for bit from the fixed seeds below. Nothing is
downloaded. All textures are gray (R = G = B), 8-bit.
"""

from __future__ import annotations

import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np

DESK_SIZE_PX = 512
"""Side of the desk texture; stretched over the 1.2 m desk it gives 2.3 mm per texel."""
DESK_SEED = 20200411
"""Seed of the desk pattern (the date of the authors' submission commit, AC §1.1)."""
NOTEBOOK_SIZE_PX = 128
"""Side of the notebook-cover texture (printed on the book and the sheet of paper)."""
NOTEBOOK_SEED = 3552827
"""Seed of the notebook pattern (the Zenodo record of the authors' dataset, AC §2.1)."""


def _value_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """Smooth noise in [0, 1], (size, size) float64: a random (cells+1)² lattice, bicubic-smoothstep blended."""
    lattice = rng.random((cells + 1, cells + 1))
    coords = np.linspace(0.0, cells, size, endpoint=False)
    cell = coords.astype(int)
    frac = coords - cell
    fade = frac * frac * (3.0 - 2.0 * frac)
    i0, i1 = cell[:, None], cell[:, None] + 1
    j0, j1 = cell[None, :], cell[None, :] + 1
    fy, fx = fade[:, None], fade[None, :]
    top = lattice[i0, j0] * (1 - fx) + lattice[i0, j1] * fx
    bottom = lattice[i1, j0] * (1 - fx) + lattice[i1, j1] * fx
    return top * (1 - fy) + bottom * fy


def desk_texture(size: int = DESK_SIZE_PX, seed: int = DESK_SEED) -> np.ndarray:
    """A wood-like desk top, (size, size, 3) uint8 gray in about [60, 200].

    Low-frequency blotches (so that any 20 cm patch seen by the camera differs from any other)
    plus a warped grain along x and a little fine noise (so that 5 mm shifts change pixels).
    """
    rng = np.random.Generator(np.random.PCG64(seed))
    blotches = sum(_value_noise(rng, size, cells) / weight
                   for cells, weight in ((3, 1.0), (7, 2.0), (16, 4.0)))
    blotches = (blotches - blotches.min()) / np.ptp(blotches)
    warp = _value_noise(rng, size, 5)
    rows = np.arange(size)[:, None] / size
    grain = 0.5 + 0.5 * np.sin(2 * np.pi * (38.0 * rows + 2.5 * warp))
    fine = rng.random((size, size))
    gray = 60.0 + 110.0 * blotches + 22.0 * grain + 10.0 * fine
    return np.repeat(np.clip(np.rint(gray), 0, 255).astype(np.uint8)[:, :, None], 3, axis=2)


def notebook_texture(size: int = NOTEBOOK_SIZE_PX, seed: int = NOTEBOOK_SEED) -> np.ndarray:
    """A ruled page with blocks of "text", (size, size, 3) uint8 gray."""
    rng = np.random.Generator(np.random.PCG64(seed))
    page = np.full((size, size), 225.0)
    line_step = size // 16
    page[line_step // 2::line_step, :] = 150.0
    for row in range(line_step, size - line_step, line_step):
        start = int(rng.integers(4, 16))
        length = int(rng.integers(size // 3, size - 8 - start))
        page[row - 4:row - 1, start:start + length] = 70.0
    page[:, 10:12] = 120.0
    return np.repeat(np.rint(page).astype(np.uint8)[:, :, None], 3, axis=2)


TEXTURES = {"desk.png": desk_texture, "notebook.png": notebook_texture}
"""File name in ``mjcf/assets/`` → the function that makes it."""


def make_textures(folder: Path) -> list[Path]:
    """Write every texture of :data:`TEXTURES` into ``folder``; return the paths written."""
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name, make in TEXTURES.items():
        path = folder / name
        iio.imwrite(path, make())
        written.append(path)
    return written


if __name__ == "__main__":
    from pemj.world.assets import mjcf_dir

    target = Path(sys.argv[1]) if len(sys.argv) > 1 else mjcf_dir() / "assets"
    make_textures(target)
