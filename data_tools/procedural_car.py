"""Procedural car bodies: a parametric family of body types (city car, hatchback, sedan, long
sedan, estate, coupe, crossover, SUV, MPV, van, pickup) with mirrors and wheels and a painted
texture, for data sets with known ground truth.

A body is lofted along its length. The side profile gives each cross-section its top (nose,
hood, windscreen, roof, rear window, trunk or bed, tail, all rounded) and its bottom (ground
clearance between the wheels, rising towards both bumpers, cut round the wheel arches). A
section is two superellipses of their own roundness, below and above the shoulder, so the lower
body tucks in towards the sills as real cars do; above the beltline the greenhouse narrows
(tumblehome). In plan the nose and tail are rounded. Door mirrors stand out at the base of
the windscreen; the overall width (``CarParameters.width``) includes them, as the box of the
mesh does, and follows KITTI's width statistics.

The texture is painted in the loft's own (u, v) = (along the length, around the section)
coordinates, with the same section function that places the vertices: body colour (KITTI-like
proportions of white, silver, grey, black and colours), dark glass all round the greenhouse,
dark wheel arches and sills; the rear and front faces have their own texture regions with
head and tail lights, grille and number plates. Wheels are tyre and hub cylinders. Every part
is a closed mesh, and every car has the same topology (same vertex and face counts).

Sizes are metres. The build frame is ShapeNetCore v2's (up +Y, front -Z, left -X), so that
``make-cars`` can write ShapeNet-layout files that go through the same loader as real ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import trimesh

CAR_TYPES = (
    "city",
    "hatchback",
    "liftback",
    "sedan",
    "long_sedan",
    "estate",
    "coupe",
    "crossover",
    "suv",
    "mpv",
    "van",
    "pickup",
)


@dataclass(frozen=True)
class _TypeMeans:
    """Typical proportions of a body type. dims: (length, overall width, height) in metres,
    scaled like KITTI's labels; profile runs are fractions of the length, heights fractions of
    the height; overhangs are fractions of the length in front of / behind the wheel centres."""

    dims: tuple
    hood: float
    screen: float
    roof: float
    rear: float
    belt: float
    nose: float
    tail: float
    deck: float  # trunk lid, or the top of a pickup's bed; only where there is a trunk
    clearance: float  # metres
    front_overhang: float
    rear_overhang: float
    roundness: tuple = (3.0, 6.0)  # upper sections, low .. high
    tumblehome: tuple = (0.18, 0.34)


_TYPES = {
    "city": _TypeMeans((3.25, 1.56, 1.5), 0.16, 0.22, 0.42, 0.14, 0.55, 0.42, 0.55, 0.6, 0.14, 0.15, 0.12, (2.8, 5.0)),
    "hatchback": _TypeMeans(
        (3.6, 1.6, 1.46), 0.2, 0.25, 0.35, 0.14, 0.56, 0.4, 0.52, 0.6, 0.14, 0.18, 0.15, (2.8, 5.0)
    ),
    "liftback": _TypeMeans(
        (4.1, 1.64, 1.45), 0.18, 0.27, 0.2, 0.27, 0.57, 0.42, 0.72, 0.72, 0.14, 0.19, 0.2, (2.8, 5.0)
    ),
    "sedan": _TypeMeans((3.95, 1.63, 1.44), 0.24, 0.2, 0.27, 0.15, 0.56, 0.4, 0.6, 0.64, 0.14, 0.19, 0.22),
    "long_sedan": _TypeMeans((4.45, 1.7, 1.46), 0.25, 0.19, 0.3, 0.14, 0.57, 0.42, 0.62, 0.65, 0.14, 0.19, 0.23),
    "estate": _TypeMeans((4.2, 1.64, 1.48), 0.24, 0.2, 0.45, 0.06, 0.56, 0.42, 0.66, 0.66, 0.14, 0.19, 0.21),
    "coupe": _TypeMeans((3.95, 1.65, 1.32), 0.27, 0.22, 0.2, 0.22, 0.58, 0.4, 0.62, 0.65, 0.12, 0.2, 0.21, (2.8, 5.0)),
    "crossover": _TypeMeans(
        (3.95, 1.66, 1.58), 0.21, 0.23, 0.34, 0.14, 0.6, 0.46, 0.62, 0.66, 0.2, 0.19, 0.18, (3.0, 6.0)
    ),
    "suv": _TypeMeans(
        (4.2, 1.72, 1.72), 0.22, 0.16, 0.52, 0.05, 0.6, 0.52, 0.9, 0.9, 0.3, 0.17, 0.17, (5.0, 9.0), (0.04, 0.2)
    ),
    "mpv": _TypeMeans(
        (4.1, 1.68, 1.66), 0.16, 0.28, 0.45, 0.06, 0.54, 0.42, 0.82, 0.82, 0.15, 0.18, 0.16, (4.0, 8.0), (0.12, 0.24)
    ),
    "van": _TypeMeans(
        (4.4, 1.72, 1.9), 0.1, 0.16, 0.7, 0.02, 0.52, 0.45, 0.95, 0.95, 0.16, 0.14, 0.14, (6.0, 10.0), (0.05, 0.14)
    ),
    "pickup": _TypeMeans(
        (4.8, 1.76, 1.74), 0.24, 0.14, 0.18, 0.02, 0.6, 0.52, 0.74, 0.74, 0.28, 0.17, 0.22, (4.0, 8.0), (0.1, 0.2)
    ),
}
# How often each type is drawn: the mix has KITTI's mean car size (h, w, l ~ 1.53, 1.63, 3.88 m).
TYPE_WEIGHTS = {
    "city": 0.1,
    "hatchback": 0.17,
    "liftback": 0.05,
    "sedan": 0.15,
    "long_sedan": 0.04,
    "estate": 0.1,
    "coupe": 0.04,
    "crossover": 0.1,
    "suv": 0.1,
    "mpv": 0.06,
    "van": 0.04,
    "pickup": 0.05,
}

# Body colours with roughly the shares of cars in KITTI's streets: white, silver and grey, black
# and dark colours most, bright colours a few.
_COLOURS = np.array(
    [
        [0.88, 0.88, 0.88],
        [0.68, 0.69, 0.71],
        [0.42, 0.43, 0.45],
        [0.07, 0.07, 0.08],
        [0.1, 0.17, 0.38],
        [0.55, 0.07, 0.07],
        [0.16, 0.26, 0.18],
        [0.55, 0.5, 0.42],
        [0.3, 0.18, 0.12],
        [0.8, 0.62, 0.15],
    ]
)
_COLOUR_SHARES = np.array([0.24, 0.2, 0.16, 0.16, 0.07, 0.06, 0.03, 0.04, 0.02, 0.02])
GLASS = np.array([0.06, 0.07, 0.09])


@dataclass(frozen=True)
class CarParameters:
    """Everything that shapes one car. Lengths in metres; profile runs are fractions of the
    length, heights fractions of the height."""

    car_type: str
    length: float
    width: float  # overall, mirror to mirror
    height: float
    hood: float
    windscreen: float
    roof: float
    rear_window: float
    beltline: float  # where the side windows start
    nose: float  # top of the nose at the very front
    nose_run: float  # fraction of the length over which the hood's front edge rounds down to the nose
    cowl: float  # how far above the beltline the hood meets the windscreen
    hood_drop: float  # how much lower the hood's front edge is than its back (the cowl)
    tail: float  # top of the tail at the very rear
    deck: float  # trunk lid / bed top
    lower_roundness: float  # superellipse exponent of the sections below the shoulder (2 = ellipse, 8 = box)
    roundness: float  # the same above the shoulder
    tumblehome: float  # how much narrower the roof is than the body
    nose_plan: float  # how much the nose is rounded in plan (0: square)
    tail_plan: float
    clearance: float  # metres between the ground and the sills
    front_lift: float  # metres the bottom rises from the front wheels to the bumper
    rear_lift: float
    front_overhang: float
    rear_overhang: float
    wheel_radius: float
    mirror_reach: float  # metres a mirror stands out from the body
    mirror_height: float  # metres
    colour: tuple

    @property
    def dimensions_hwl(self) -> tuple[float, float, float]:
        return (self.height, self.width, self.length)

    @property
    def body_width(self) -> float:
        return self.width - 2 * self.mirror_reach


def sample_parameters(rng: np.random.Generator, car_type: str | None = None) -> CarParameters:
    """Draw a car: type by ``TYPE_WEIGHTS`` unless given; sizes spread like KITTI cars."""
    car_type = car_type or str(rng.choice(CAR_TYPES, p=[TYPE_WEIGHTS[t] for t in CAR_TYPES]))
    if car_type not in _TYPES:
        raise ValueError(f"car_type must be one of {', '.join(CAR_TYPES)}, got {car_type!r}")
    mean = _TYPES[car_type]
    # The type table's sizes times a common factor that brings the drawn mix to KITTI's means.
    length, width, height = (
        m * k * (1 + s * rng.standard_normal()) for m, k, s in zip(mean.dims, (0.98, 0.99, 1.0), (0.06, 0.04, 0.05))
    )

    def jitter(value, spread=0.2):
        return float(value * (1 + spread * rng.uniform(-1, 1)))

    def near(value, spread):
        return float(value + spread * rng.uniform(-1, 1))

    colour = _COLOURS[rng.choice(len(_COLOURS), p=_COLOUR_SHARES)] * rng.uniform(0.9, 1.08) + rng.normal(0, 0.015, 3)
    belt = near(mean.belt, 0.04)
    return CarParameters(
        car_type=car_type,
        length=float(length),
        width=float(width),
        height=float(height),
        hood=jitter(mean.hood, 0.25),
        windscreen=jitter(mean.screen, 0.25),
        roof=jitter(mean.roof, 0.25),
        rear_window=jitter(mean.rear, 0.35),
        beltline=belt,
        nose=min(near(mean.nose, 0.08), belt - 0.04),
        nose_run=float(rng.uniform(0.05, 0.1)),
        cowl=float(rng.uniform(0.02, 0.11)),
        hood_drop=float(rng.uniform(0.0, 0.1)),
        tail=min(near(mean.tail, 0.1), 0.97),
        deck=min(near(mean.deck, 0.05), 0.97),
        lower_roundness=float(rng.uniform(2.5, 6.0)),
        roundness=float(rng.uniform(*mean.roundness)),
        tumblehome=float(rng.uniform(*mean.tumblehome)),
        nose_plan=float(rng.uniform(0.15, 0.55)),
        tail_plan=float(rng.uniform(0.1, 0.45)),
        clearance=jitter(mean.clearance, 0.3),
        front_lift=float(rng.uniform(0.0, 0.25)),
        rear_lift=float(rng.uniform(0.0, 0.25)),
        front_overhang=jitter(mean.front_overhang, 0.15),
        rear_overhang=jitter(mean.rear_overhang, 0.15),
        wheel_radius=float(rng.uniform(0.29, 0.35)) * (1.12 if car_type in ("suv", "pickup", "van") else 1.0),
        mirror_reach=float(rng.uniform(0.07, 0.15)),
        mirror_height=float(rng.uniform(0.11, 0.2)),
        colour=tuple(float(c) for c in np.clip(colour, 0, 1)),
    )


def _runs(p: CarParameters) -> np.ndarray:
    """Start of each profile part along x in [0, 1] (0 = rear): trunk, rear window, roof,
    windscreen, hood, and 1 at the nose."""
    trunk = max(0.02, 1.0 - p.hood - p.windscreen - p.roof - p.rear_window)
    keys = np.cumsum([0.0, trunk, p.rear_window, p.roof, p.windscreen, p.hood])
    return keys / keys[-1]


def _smooth(x: np.ndarray, keys_x, keys_h, width: float = 0.035) -> np.ndarray:
    """The polyline through (keys_x, keys_h) averaged over a window of ``width``: rounded corners."""
    fine = np.linspace(-width, 1 + width, 600)
    line = np.interp(fine, keys_x, keys_h)
    kernel = max(1, int(round(width / (fine[1] - fine[0]))))
    padded = np.pad(line, kernel, mode="edge")
    rounded = np.convolve(padded, np.ones(2 * kernel + 1) / (2 * kernel + 1), mode="same")[kernel:-kernel]
    return np.interp(x, fine, rounded)


def _top_line(p: CarParameters, x: np.ndarray) -> np.ndarray:
    """Top of the body in metres at x in [0, 1] (0 = rear, 1 = front)."""
    runs = _runs(p)
    h, belt = p.height, p.beltline * p.height
    cowl = belt + p.cowl * h
    tail, deck = p.tail * h, p.deck * h
    if runs[1] - runs[0] < 0.05:  # no real trunk: the rear window runs down into the tail
        deck = max(deck, tail)
    keys_x = [0.0, 0.03, runs[1], runs[2], runs[3], runs[4], 1.0 - p.nose_run, 1.0]
    keys_h = [tail, deck, deck, h, 0.99 * h, cowl, cowl - p.hood_drop * h, p.nose * h]
    order = np.argsort(keys_x, kind="stable")
    return _smooth(x, np.asarray(keys_x)[order], np.asarray(keys_h)[order])


def _wheel_centres(p: CarParameters) -> np.ndarray:
    """x of the rear and front axles, metres from the car's centre (forward positive)."""
    return np.array([-0.5 * p.length + p.rear_overhang * p.length, 0.5 * p.length - p.front_overhang * p.length])


def _bottom_line(p: CarParameters, x: np.ndarray, top: np.ndarray) -> np.ndarray:
    """Bottom of the body in metres: clearance between the wheels, lifted towards the bumpers
    and cut round the wheel arches; never closer than 0.12 m below the top."""
    forward = (x - 0.5) * p.length
    rear_axle, front_axle = _wheel_centres(p)
    bottom = np.full_like(x, p.clearance)
    bottom = bottom + p.front_lift * np.clip((forward - front_axle) / max(0.5 * p.length - front_axle, 1e-3), 0, 1)
    bottom = bottom + p.rear_lift * np.clip((rear_axle - forward) / max(rear_axle + 0.5 * p.length, 1e-3), 0, 1)
    arch = p.wheel_radius + 0.04
    for axle in (rear_axle, front_axle):
        dx = np.clip(np.abs(forward - axle), 0, arch)
        bottom = np.maximum(
            bottom, np.where(np.abs(forward - axle) < arch, p.wheel_radius + np.sqrt(arch**2 - dx**2), 0.0)
        )
    return np.minimum(bottom, top - 0.12)


def _plan_width(p: CarParameters, x: np.ndarray) -> np.ndarray:
    """Half width of the body (without mirrors) at x in [0, 1]: rounded towards both ends."""
    run = 0.09
    front = np.clip((1 - x) / run, 0, 1)
    rear = np.clip(x / run, 0, 1)
    factor = (1 - p.nose_plan * (1 - np.sqrt(1 - (1 - front) ** 2))) * (
        1 - p.tail_plan * (1 - np.sqrt(1 - (1 - rear) ** 2))
    )
    return 0.5 * p.body_width * factor


def _superellipse(values: np.ndarray, exponent: float) -> np.ndarray:
    return np.sign(values) * np.abs(values) ** (2.0 / exponent)


def _outline(p: CarParameters, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Top and bottom of the body in metres at stations ``x`` in [0, 1]."""
    top = _top_line(p, x)
    return top, _bottom_line(p, x, top)


def _section(
    p: CarParameters, x: np.ndarray, angle: np.ndarray, top: np.ndarray, bottom: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Body surface points at stations ``x`` in [0, 1] (with their ``_outline``) and section
    angles (0 = right side, pi / 2 = top), broadcast together: (lateral in metres, height in
    metres, vertical in [-1, 1])."""
    c, s = np.cos(angle), np.sin(angle)
    upper = s >= 0
    lateral = np.where(upper, _superellipse(c, p.roundness), _superellipse(c, p.lower_roundness))
    vertical = np.where(upper, _superellipse(s, p.roundness), _superellipse(s, p.lower_roundness))
    belt = p.beltline * p.height
    # The widest line (the shoulder) a little below the beltline, kept inside the section.
    shoulder = np.clip(belt - 0.08 * p.height, bottom + 0.3 * (top - bottom), top - 0.3 * (top - bottom))
    height = np.where(upper, shoulder + (top - shoulder) * vertical, shoulder + (shoulder - bottom) * vertical)
    above = np.clip((height - belt) / np.maximum(top - belt, 1e-3), 0, 1)
    half_width = _plan_width(p, x) * (1 - p.tumblehome * above**0.7)
    return half_width * lateral, height, vertical


# The section ring starts and ends under the car, where its texture seam is never seen, and
# the body's texels keep a texel off the edges of their band so that filtering never reaches
# the tyre colour below it.
_SEAM_ANGLE = 1.5 * math.pi
_BAND_INSET = 2.0 / 256


def _body_v(t: np.ndarray) -> np.ndarray:
    """Texture v (up) of ring position t in [0, 1]: the body is the image's upper half."""
    return 0.5 + 0.5 * (_BAND_INSET + (1 - 2 * _BAND_INSET) * t)


def _body(p: CarParameters, stations: int, ring: int):
    # Denser towards the ends, where the nose and tail curve most.
    x = 0.5 * (0.5 - 0.5 * np.cos(np.linspace(0, math.pi, stations))) + 0.5 * np.linspace(0, 1, stations)
    # ring + 1 points a station: the first and last coincide with different texture v.
    t = np.linspace(0, 1, ring + 1)
    zs, ys, _ = _section(p, x[:, None], _SEAM_ANGLE + 2 * math.pi * t[None, :ring], *_outline(p, x[:, None]))
    # The closing point is a copy, not a recomputation: the superellipse turns the rounding of
    # cos(3 pi / 2) into micrometres, which would leave a sliver open at the seam.
    zs, ys = np.concatenate([zs, zs[:, :1]], 1), np.concatenate([ys, ys[:, :1]], 1)
    forward = (x - 0.5) * p.length
    verts = np.stack([np.broadcast_to(forward[:, None], ys.shape), ys, zs], -1).reshape(-1, 3)
    points = ring + 1
    faces = []
    for i in range(stations - 1):
        for j in range(ring):
            a = i * points + j
            b, c = a + 1, a + points
            faces += [[a, c, b], [b, c, c + 1]]
    uv_parts = [np.stack([np.repeat(x, points), np.tile(_body_v(t), stations)], 1)]
    # The end caps get their own vertices and UVs, in the texture's cap regions (see
    # ``_paint``), so lights and plates are painted on the flat rear and front faces instead
    # of being smeared across a fan of body UVs.
    for first, front in ((0, False), ((stations - 1) * points, True)):
        base = len(verts)
        ring_verts = verts[first : first + ring]
        centre_vert = ring_verts.mean(0, keepdims=True)
        verts = np.concatenate([verts, ring_verts, centre_vert])
        uv_parts.append(_cap_uv(p, np.concatenate([ring_verts, centre_vert]), front))
        middle = base + ring
        for j in range(ring):
            a, b = base + j, base + (j + 1) % ring
            faces.append([middle, b, a] if front else [middle, a, b])
    return verts, np.array(faces), np.concatenate(uv_parts)


def _cap_uv(p: CarParameters, points: np.ndarray, front: bool) -> np.ndarray:
    """(N, 3) cap points (x along, y up, z lateral) -> (N, 2) texture (u, v) in the build's
    "texture" convention: u in the left (rear) or right (front) half, v in [0, 1) of the cap band."""
    lateral = np.clip(points[:, 2] / p.body_width + 0.5, 0, 1)
    height = np.clip(points[:, 1] / p.height, 0, 1)
    return np.stack([0.5 * lateral + (0.5 if front else 0.0), 0.25 * height], 1)


def _paint_cap(p: CarParameters, rows: int, cols: int, front: bool, glass: np.ndarray) -> np.ndarray:
    """(rows, cols, 3) float image of the rear or front face: row 0 at the car's full height,
    columns across its body width."""
    heights = (1 - (np.arange(rows) + 0.5) / rows) * p.height
    lateral = ((np.arange(cols) + 0.5) / cols - 0.5) * p.body_width
    hh, ll = np.meshgrid(heights, np.abs(lateral), indexing="ij")
    w = p.body_width
    end_top = (p.nose if front else p.tail) * p.height
    image = np.ones((rows, cols, 3)) * np.array(p.colour) * 0.9
    lamp_top = end_top - 0.04
    lamp_band = (hh > lamp_top - 0.13) & (hh < lamp_top)
    lamps = lamp_band & (ll > 0.26 * w) & (ll < 0.46 * w)
    if front:
        grille = (hh > lamp_top - 0.2) & (hh < lamp_top - 0.02) & (ll < 0.22 * w)
        image[grille] = [0.05, 0.05, 0.06]
        image[lamps] = [0.95, 0.94, 0.86]
        plate = (np.abs(hh - (p.clearance + p.front_lift + 0.16)) < 0.055) & (ll < 0.2 * w)
    else:
        image[lamps] = [0.7, 0.03, 0.03]
        image[lamp_band & (ll > 0.3 * w) & (ll < 0.35 * w)] = [0.9, 0.55, 0.1]  # indicator
        plate = (np.abs(hh - (lamp_top - 0.25)) < 0.055) & (ll < 0.2 * w)
    image[plate] = [0.92, 0.92, 0.9]
    image[hh > max(end_top, p.beltline * p.height + 0.04)] = glass  # a tall (van, SUV) end reaches the window line
    image[hh < p.clearance + 0.1] *= 0.3  # bumper's lower edge, dark
    return image


def _paint(p: CarParameters, rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Texture (size, size, 3) uint8. Image rows from the top: the body in its (u, v) (upper
    half), then tyres, hubs and mirrors side by side, then the rear (left) and front (right) faces."""
    body_rows = size // 2
    u = (np.arange(size) + 0.5) / size
    v = (np.arange(body_rows) + 0.5) / body_rows
    uu, vv = np.meshgrid(u, v)
    # Image row r holds texture v = 1 - (r + 0.5) / size (v up); invert ``_body_v``.
    ring_t = np.clip(((1 - 0.5 * vv - 0.5) * 2 - _BAND_INSET) / (1 - 2 * _BAND_INSET), 0, 1)
    top, bottom = (line[None] for line in _outline(p, u))  # per column: x runs along the image's width
    lateral, height, vertical = _section(p, uu, _SEAM_ANGLE + 2 * math.pi * ring_t, top, bottom)
    colour = np.ones((body_rows, size, 3)) * np.array(p.colour)
    colour *= (0.9 + 0.1 * np.clip(vertical, 0, 1))[..., None]  # a little shading baked in
    runs = _runs(p)
    belt = p.beltline * p.height
    glass = GLASS + 0.04 * rng.uniform()
    greenhouse = (uu > runs[1] + 0.005) & (uu < runs[4] - 0.005) & (height > belt + 0.03)
    # The windscreen and rear window are the top itself; over the roof only the sides are glass.
    on_roof = (uu > runs[2] + 0.02) & (uu < runs[3] - 0.02) & (height > top - 0.05)
    colour[greenhouse & ~on_roof] = glass
    # Lights wrapping round the corners, a little way along the body from each end.
    side = np.abs(lateral) > 0.3 * p.body_width
    colour[side & (uu > 0.97) & (np.abs(height - (p.nose * p.height - 0.1)) < 0.06)] = [0.95, 0.94, 0.86]
    colour[side & (uu < 0.03) & (np.abs(height - (p.tail * p.height - 0.1)) < 0.06)] = [0.7, 0.03, 0.03]
    colour[height < bottom + 0.1] *= 0.3  # dark sills, bumpers' lower edge and wheel arches
    image = np.zeros((size, size, 3))
    image[:body_rows] = colour
    band = size // 4
    image[body_rows : body_rows + band, : size // 2] = [0.04, 0.04, 0.04]  # tyres
    image[body_rows : body_rows + band, size // 2 : 3 * size // 4] = [0.6, 0.6, 0.62]  # hubs
    image[body_rows : body_rows + band, 3 * size // 4 :] = np.array(p.colour) * 0.85  # mirrors
    image[body_rows + band :, : size // 2] = _paint_cap(p, size - body_rows - band, size // 2, False, glass)
    image[body_rows + band :, size // 2 :] = _paint_cap(p, size - body_rows - band, size // 2, True, glass)
    # Paint is never perfectly even; a smooth variation (not per-pixel noise, which would make
    # the PNG incompressible and slow to write) breaks up the flat colours.
    image += cv2.resize(rng.normal(0, 0.02, (size // 8, size // 8, 3)), (size, size), interpolation=cv2.INTER_LINEAR)
    return (np.clip(image, 0, 1) * 255).astype(np.uint8)


def _mirror(p: CarParameters, side: int) -> np.ndarray:
    """Transform (4, 4) of a unit box into the door mirror on ``side`` (+1 right, -1 left)."""
    runs = _runs(p)
    x = runs[4] - 0.5 * (runs[4] - runs[3])  # at the front of the side windows, behind the windscreen's base
    belt = p.beltline * p.height
    inner = _plan_width(p, np.array([x]))[0] * 0.85
    outer = 0.5 * p.width
    transform = np.diag([0.2, p.mirror_height, outer - inner, 1.0])
    transform[:3, 3] = [(x - 0.5) * p.length, belt + 0.5 * p.mirror_height, side * 0.5 * (outer + inner)]
    return transform


def build_car(p: CarParameters, rng: np.random.Generator, stations: int = 56, ring: int = 32) -> trimesh.Trimesh:
    """One textured mesh (body, mirrors and wheels) in ShapeNet v2 axes (up +Y, front -Z),
    metres, bottom of the wheels at y = 0, centred in x and z."""
    verts, faces, uv = _body(p, stations, ring)
    parts_v, parts_f, parts_uv = [verts], [faces], [uv]
    offset = len(verts)
    for side in (-1, 1):
        box = trimesh.creation.box(transform=_mirror(p, side))
        parts_v.append(box.vertices)
        parts_f.append(box.faces + offset)
        parts_uv.append(np.tile([[0.875, 0.375]], (len(box.vertices), 1)))
        offset += len(box.vertices)
    tyre_width = 0.2 + 0.03 * p.body_width
    for axle in _wheel_centres(p):
        for z_sign in (-1, 1):
            for radius, width, u_coord in (
                (p.wheel_radius, tyre_width, 0.25),
                (0.62 * p.wheel_radius, tyre_width + 0.02, 0.625),
            ):
                cyl = trimesh.creation.cylinder(radius=radius, height=width, sections=20)  # axis along z: lateral
                cyl.apply_translation([axle, p.wheel_radius, z_sign * (p.body_width / 2 - tyre_width / 2 + 0.02)])
                parts_v.append(cyl.vertices)
                parts_f.append(cyl.faces + offset)
                parts_uv.append(np.tile([[u_coord, 0.375]], (len(cyl.vertices), 1)))
                offset += len(cyl.vertices)
    verts = np.concatenate(parts_v)
    # Build frame: x forward, y up, z to the right; ShapeNet v2: front -Z, up +Y, left -X.
    # (x, y, z) -> (z, y, -x) is a rotation, so the winding stays outward.
    v2 = np.stack([verts[:, 2], verts[:, 1], -verts[:, 0]], 1)
    v2[:, 1] -= v2[:, 1].min()
    texture = _paint(p, rng)
    from PIL import Image

    # White diffuse factor: the texture alone carries the colour.
    material = trimesh.visual.material.SimpleMaterial(image=Image.fromarray(texture), diffuse=[255, 255, 255, 255])
    visual = trimesh.visual.TextureVisuals(uv=np.concatenate(parts_uv), material=material)
    return trimesh.Trimesh(v2, np.concatenate(parts_f), visual=visual, process=False)


def random_car(seed: int, car_type: str | None = None) -> tuple[CarParameters, trimesh.Trimesh]:
    rng = np.random.default_rng(seed)
    params = sample_parameters(rng, car_type)
    return params, build_car(params, rng)


__all__ = ["CAR_TYPES", "TYPE_WEIGHTS", "CarParameters", "sample_parameters", "build_car", "random_car"]
