"""Randomization levels (the paper's Table S2) and their IID / OOD pools.

Every randomized factor draws from a pool whose values are split once, deterministically,
into *training* values (demonstrations and IID trials) and *held-out* values (OOD trials
only). The held-out values are chosen so that an OOD trial measures generalization, not
interpolation between training values:

* a :class:`CellPool` (placements, look-at offsets) cuts a continuous box into a grid of
  cells and holds out a *band*: the cells of the last bin along its first axis with more
  than one bin (the quarter of the box with the largest ``x`` for 4 bins). OOD values lie
  outside the range of every training value along that axis;
* a :class:`Pool` holds discrete values, held out by kind (``hold_out``): ``"every"``
  (categorical values: textures, tints, colour jitter) every ``held_out_every``-th value,
  each never seen in training; ``"ends"`` (ordered numbers: camera azimuth, elevation,
  distance, field of view, specular reflectance) the smallest and largest values, so
  that OOD lies outside the training range on both sides; ``"arc"`` (angles around a
  full circle: table yaw) a contiguous arc at the end of the list, since on a circle
  every isolated value lies between two seen ones.

What each level draws (everything else stays at its L0 default)::

    L0  object placement (task-specific cell pools: position and yaw)
    L1  L0 + wall / floor / table textures, tints and specular reflectance, object
        colour jitter within its class (hue, saturation, value), table yaw
    L2  L1 + camera position (azimuth, elevation, distance), look-at offset, field of view

Examples:
    >>> import numpy as np
    >>> pool = Pool("texture", tuple(range(8)))
    >>> pool.values_for("iid"), pool.values_for("ood")
    ((0, 1, 2, 4, 5, 6), (3, 7))
    >>> Pool("fovy", (38, 40, 42, 44, 46, 48, 50, 52), hold_out="ends").values_for("ood")
    (38, 52)
    >>> Pool("yaw", tuple(range(0, 360, 45)), hold_out="arc").values_for("ood")
    (270, 315)
    >>> cells = CellPool("xy", low=(-1, -1), high=(1, 1), bins=(4, 4))
    >>> x = cells.sample(np.random.default_rng(0), "ood")
    >>> bool(cells.split_of(x) == "ood"), bool(x[0] >= 0.5)
    (True, True)
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from dipole_trl.envs.mjcf import SURFACE_TEXTURES

__all__ = [
    "LEVELS",
    "SPLITS",
    "Level",
    "Split",
    "HoldOut",
    "Pool",
    "CellPool",
    "Slot",
    "Appearance",
    "CameraPose",
    "APPEARANCE_POOLS",
    "CAMERA_POOLS",
    "TABLE_YAW_POOL",
    "DEFAULT_CAMERA",
    "check_level",
    "check_split",
    "jitter_colour",
    "sample_appearance",
    "sample_camera",
    "sample_table_yaw",
]

Level = Literal["L0", "L1", "L2"]
Split = Literal["iid", "ood"]
LEVELS: tuple[str, ...] = ("L0", "L1", "L2")
SPLITS: tuple[str, ...] = ("iid", "ood")


def check_level(level: str) -> str:
    """Returns ``level`` or raises ``ValueError`` listing the valid levels."""
    if level not in LEVELS:
        raise ValueError(f"unknown level {level!r}; valid levels are {list(LEVELS)}")
    return level


def check_split(split: str) -> str:
    """Returns ``split`` or raises ``ValueError`` listing the valid splits."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; valid splits are {list(SPLITS)}")
    return split


HoldOut = Literal["every", "ends", "arc"]


@dataclass(frozen=True)
class Pool:
    """A discrete pool of ``n`` values, ``n // held_out_every`` of them held out.

    ``hold_out`` says which, by the kind of value (``"ends"`` and ``"arc"`` hold out at
    least one):

    * ``"every"`` -- categorical values (indices ``k-1, 2k-1, ...``, ``k =
      held_out_every``): a texture or tint never seen in training;
    * ``"ends"`` -- ordered numbers: the smallest and largest values (the larger end
      takes the odd one), so that OOD lies outside the training range;
    * ``"arc"`` -- angles covering a full circle, in order: the last values, a
      contiguous arc (an isolated angle would lie between two training angles).
    """

    name: str
    values: tuple
    held_out_every: int = 4
    hold_out: HoldOut = "every"

    def __post_init__(self) -> None:
        if self.hold_out not in ("every", "ends", "arc"):
            raise ValueError(f"hold_out: got {self.hold_out!r}, expected 'every', 'ends' or 'arc'")

    def _held_out(self) -> set[int]:
        n, k = len(self.values), self.held_out_every
        if self.hold_out == "every":
            return {i for i in range(n) if i % k == k - 1}
        count = max(1, n // k)
        if self.hold_out == "arc":
            return set(range(n - count, n))
        order = sorted(range(n), key=lambda i: self.values[i])
        low = count // 2
        return set(order[:low]) | set(order[n - (count - low) :])

    def values_for(self, split: str) -> tuple:
        """The values a split may draw (in the pool's order)."""
        check_split(split)
        held, want = self._held_out(), split == "ood"
        return tuple(v for i, v in enumerate(self.values) if (i in held) == want)

    def sample(self, rng: np.random.Generator, split: str):
        values = self.values_for(split)
        return values[int(rng.integers(len(values)))]


@dataclass(frozen=True)
class CellPool:
    """A box ``[low, high]`` cut into a grid of ``bins`` cells, split by a band of cells.

    The held-out cells are the last bin along the *band axis*, the first axis with more
    than one bin: with 4 bins, the quarter of the box with the largest values along that
    axis (for a task's placement pool, the table frame's ``x``: the right-hand side seen
    from the camera). A band, not cells interleaved with training cells, so that an OOD
    value lies outside the range of every training value along that axis: OOD measures
    extrapolation to an unseen region, as the paper's OOD placements do. The other axes
    (``y``, yaw) are drawn over their whole range in both splits.
    """

    name: str
    low: tuple[float, ...]
    high: tuple[float, ...]
    bins: tuple[int, ...]
    _cells: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        if not any(b > 1 for b in self.bins):
            raise ValueError(
                f"{self.name}: bins {list(self.bins)} leave no cell to hold out; "
                "expected an axis with at least 2 bins"
            )

    @property
    def band_axis(self) -> int:
        """The axis along which the held-out band lies (first axis with > 1 bin)."""
        return next(i for i, b in enumerate(self.bins) if b > 1)

    def cells_for(self, split: str) -> list[tuple[int, ...]]:
        check_split(split)
        if split not in self._cells:
            grid = np.stack(np.meshgrid(*[np.arange(b) for b in self.bins], indexing="ij"), -1)
            grid = grid.reshape(-1, len(self.bins))
            held = grid[:, self.band_axis] == self.bins[self.band_axis] - 1
            chosen = grid[held] if split == "ood" else grid[~held]
            self._cells[split] = [tuple(int(c) for c in cell) for cell in chosen]
        return self._cells[split]

    def range_for(self, split: str) -> tuple[float, float]:
        """The interval of the band axis that ``split`` draws from: ``(low, high)``."""
        a = self.band_axis
        low, high, bins = float(self.low[a]), float(self.high[a]), self.bins[a]
        edge = low + (high - low) * (bins - 1) / bins
        return (edge, high) if check_split(split) == "ood" else (low, edge)

    def sample(self, rng: np.random.Generator, split: str) -> np.ndarray:
        """A uniform value inside a random cell of ``split``, float64 [len(bins)]."""
        cells = self.cells_for(split)
        cell = np.asarray(cells[int(rng.integers(len(cells)))], float)
        low, high = np.asarray(self.low, float), np.asarray(self.high, float)
        width = (high - low) / np.asarray(self.bins, float)
        return low + (cell + rng.random(len(self.bins))) * width

    def split_of(self, value) -> str:
        """Which split the cell holding ``value`` belongs to (by its band-axis coordinate)."""
        a = self.band_axis
        low, high, bins = float(self.low[a]), float(self.high[a]), self.bins[a]
        index = int((float(np.asarray(value, float)[a]) - low) / (high - low) * bins)
        return "ood" if min(max(index, 0), bins - 1) == bins - 1 else "iid"


@dataclass(frozen=True)
class Slot:
    """A small init region of one object, with its held-out band beside it (as LIBERO's).

    LIBERO's scene files give every object of a task its own small region and yaw range
    (``(:ranges ((x0 y0 x1 y1)))``, ``(:yaw_rotation ((a b)))``); its "original task" (the
    paper's L0) draws within them. A slot is such a region: the square ``centre +- half``
    (table frame, metres) and the yaw ``yaw +- yaw_range``. The held-out (OOD) values lie in
    the band ``band`` metres wide just outside the square, on its ``side``: ``"-x"``,
    ``"+x"``, ``"-y"`` or ``"+y"``; the other axis and the yaw keep their training range.

    Examples:
        >>> slot = Slot(centre=(0.1, -0.1), half=0.05, yaw_range=0.25, side="-y")
        >>> rng = np.random.default_rng(0)
        >>> x, y, yaw = slot.sample(rng, "ood")
        >>> slot.split_of((x, y)), -0.19 <= y <= -0.15
        ('ood', True)
    """

    centre: tuple[float, float]
    half: float
    yaw_range: float = 0.0
    yaw: float = 0.0
    side: Literal["-x", "+x", "-y", "+y"] = "-y"
    band: float = 0.04

    def bounds(self, split: str) -> tuple[np.ndarray, np.ndarray]:
        """``(low, high)`` of ``(x, y)`` that ``split`` draws from, float64 [2] each."""
        c = np.asarray(self.centre, float)
        low, high = c - self.half, c + self.half
        if check_split(split) == "ood":
            axis, sign = (0 if self.side[1] == "x" else 1), (1.0 if self.side[0] == "+" else -1.0)
            edge = c[axis] + sign * self.half
            low[axis], high[axis] = sorted((edge, edge + sign * self.band))
        return low, high

    def sample(self, rng: np.random.Generator, split: str) -> np.ndarray:
        """A uniform ``(x, y, yaw)`` of ``split``, float64 [3]."""
        low, high = self.bounds(split)
        xy = low + rng.random(2) * (high - low)
        yaw = self.yaw + (2.0 * rng.random() - 1.0) * self.yaw_range
        return np.array([xy[0], xy[1], yaw])

    def split_of(self, xy, tol: float = 1e-9) -> str | None:
        """``"iid"`` or ``"ood"`` for a position inside the square or the band, else ``None``."""
        xy = np.asarray(xy, float)[:2]
        for split in ("iid", "ood"):
            low, high = self.bounds(split)
            if np.all(xy >= low - tol) and np.all(xy <= high + tol):
                return split
        return None


# ---------------------------------------------------------------------- appearance
def _palette(n: int, sat: float, val: float, offset: float = 0.0) -> tuple:
    return tuple(
        tuple(round(c, 4) for c in colorsys.hsv_to_rgb((offset + i / n) % 1.0, sat, val))
        for i in range(n)
    )


# Tints for the surfaces: light, desaturated colours (walls), mid tones (floor, table).
APPEARANCE_POOLS = {
    "wall_texture": Pool("wall_texture", tuple(range(len(SURFACE_TEXTURES)))),
    "floor_texture": Pool("floor_texture", tuple(range(len(SURFACE_TEXTURES)))),
    "table_texture": Pool("table_texture", tuple(range(len(SURFACE_TEXTURES)))),
    "wall_tint": Pool("wall_tint", _palette(12, 0.25, 0.85)),
    "floor_tint": Pool("floor_tint", _palette(12, 0.45, 0.5, offset=0.04)),
    "table_tint": Pool("table_tint", _palette(12, 0.35, 0.7, offset=0.02)),
    # Specular reflectance of each surface's material (the paper's "specular reflectance").
    "wall_specular": Pool(
        "wall_specular", (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8), hold_out="ends"
    ),
    "floor_specular": Pool(
        "floor_specular", (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8), hold_out="ends"
    ),
    "table_specular": Pool(
        "table_specular", (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8), hold_out="ends"
    ),
    # Object colour jitter inside its class: (hue shift, saturation scale, value scale).
    "object_jitter": Pool(
        "object_jitter",
        tuple(
            (dh, ds, dv) for dh in (-0.025, 0.0, 0.025) for ds in (0.8, 1.0) for dv in (0.8, 1.0)
        ),
        held_out_every=3,
    ),
}
DEFAULT_SURFACES = {  # L0: (texture index, tint, specular)
    "wall": (0, (0.82, 0.80, 0.76), 0.1),
    "floor": (1, (0.45, 0.42, 0.40), 0.1),
    "table": (0, (0.62, 0.48, 0.34), 0.1),
}
# A contiguous 90-degree arc (270..350 degrees) is held out: yaws of a full circle.
TABLE_YAW_POOL = Pool(
    "table_yaw", tuple(math.radians(d) for d in range(0, 360, 10)), hold_out="arc"
)


@dataclass(frozen=True)
class Appearance:
    """Surface materials and the object colour jitter of one episode."""

    surfaces: dict  # surface name -> (texture index, tint rgb, specular)
    object_jitter: tuple[float, float, float]


def sample_appearance(rng: np.random.Generator, level: str, split: str) -> Appearance:
    """L0 -> the default appearance; L1 / L2 -> textures, tints and colour jitter of ``split``."""
    if check_level(level) == "L0":
        return Appearance(dict(DEFAULT_SURFACES), (0.0, 1.0, 1.0))
    surfaces = {
        s: tuple(
            APPEARANCE_POOLS[f"{s}_{factor}"].sample(rng, split)
            for factor in ("texture", "tint", "specular")
        )
        for s in ("wall", "floor", "table")
    }
    return Appearance(surfaces, APPEARANCE_POOLS["object_jitter"].sample(rng, split))


def jitter_colour(rgb, jitter) -> tuple[float, float, float, float]:
    """An object colour moved by ``(hue shift, saturation scale, value scale)``; keeps its hue class."""
    h, s, v = colorsys.rgb_to_hsv(*rgb)
    dh, ds, dv = jitter
    r, g, b = colorsys.hsv_to_rgb((h + dh) % 1.0, min(1.0, s * ds), min(1.0, v * dv))
    return (r, g, b, 1.0)


def sample_table_yaw(rng: np.random.Generator, level: str, split: str) -> float:
    """L0 -> 0; L1 / L2 -> a yaw (radians) of ``split`` from a 10-degree pool."""
    if check_level(level) == "L0":
        return 0.0
    return float(TABLE_YAW_POOL.sample(rng, split))


# ---------------------------------------------------------------------- camera
@dataclass(frozen=True)
class CameraPose:
    """A camera on a sphere around the workspace, looking at ``target`` (world frame)."""

    azimuth: float  # degrees, 0 = in front of the table (on -y), positive = counter-clockwise
    elevation: float  # degrees above the table plane
    distance: float  # metres from target
    fovy: float  # vertical field of view, degrees
    target: tuple[float, float, float]

    def eye(self) -> np.ndarray:
        az, el = math.radians(self.azimuth - 90.0), math.radians(self.elevation)
        offset = self.distance * np.array(
            [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
        )
        return np.asarray(self.target) + offset


DEFAULT_CAMERA = CameraPose(
    azimuth=0.0, elevation=50.0, distance=1.0, fovy=45.0, target=(0.0, 0.0, 0.78)
)
CAMERA_POOLS = {
    # Ordered numbers: the extremes are held out (OOD views lie beyond the training ones).
    "azimuth": Pool("azimuth", tuple(float(a) for a in range(-40, 41, 5)), hold_out="ends"),
    "elevation": Pool("elevation", tuple(float(e) for e in range(35, 71, 5)), hold_out="ends"),
    "distance": Pool("distance", (0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.15, 1.2), hold_out="ends"),
    "fovy": Pool("fovy", (38.0, 40.0, 42.0, 44.0, 46.0, 48.0, 50.0, 52.0), hold_out="ends"),
    "target": CellPool("target", low=(-0.08, -0.08), high=(0.08, 0.08), bins=(4, 4)),
}


def sample_camera(rng: np.random.Generator, level: str, split: str) -> CameraPose:
    """L0 / L1 -> the default camera; L2 -> a pose of ``split`` around the workspace."""
    if check_level(level) != "L2":
        return DEFAULT_CAMERA
    p = CAMERA_POOLS
    tx, ty = p["target"].sample(rng, split)
    return CameraPose(
        azimuth=p["azimuth"].sample(rng, split),
        elevation=p["elevation"].sample(rng, split),
        distance=p["distance"].sample(rng, split),
        fovy=p["fovy"].sample(rng, split),
        target=(float(tx), float(ty), DEFAULT_CAMERA.target[2]),
    )
