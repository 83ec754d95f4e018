"""Procedural car bodies: a parametric family (sedan, hatchback, SUV, van, pickup, coupe,
estate) with wheels and a painted texture, for data sets with known ground truth.

A body is lofted along its length: a side profile (the roof line over hood, windscreen, roof,
rear window and trunk) gives the top of each cross-section, a superellipse of adjustable
roundness gives its shape, and the greenhouse above the beltline narrows (tumblehome). The
texture is painted in the loft's own (u, v) = (along the length, around the section)
coordinates: body colour, a dark window band, head and tail lights, number plates. Wheels are
tyre and hub cylinders. Every part is a closed mesh.

Sizes are metres. The build frame is ShapeNetCore v2's (up +Y, front -Z, left -X), so that
``make-cars`` can write ShapeNet-layout files that go through the same loader as real ones.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh

CAR_TYPES = ("sedan", "hatchback", "suv", "van", "pickup", "coupe", "estate")

# Per type: means of (length, width, height) in metres and profile fractions of the length:
# hood, windscreen run, roof, rear window run (the rest is trunk / bed).
_TYPE_MEANS = {
    "sedan": dict(dims=(3.86, 1.62, 1.45), hood=0.26, screen=0.14, roof=0.26, rear=0.14, belt=0.55),
    "hatchback": dict(dims=(3.5, 1.58, 1.48), hood=0.22, screen=0.16, roof=0.36, rear=0.08, belt=0.55),
    "suv": dict(dims=(3.96, 1.69, 1.68), hood=0.22, screen=0.12, roof=0.46, rear=0.06, belt=0.58),
    "van": dict(dims=(4.23, 1.71, 1.9), hood=0.12, screen=0.12, roof=0.68, rear=0.04, belt=0.5),
    "pickup": dict(dims=(4.5, 1.76, 1.75), hood=0.24, screen=0.12, roof=0.18, rear=0.04, belt=0.6),
    "coupe": dict(dims=(3.77, 1.63, 1.32), hood=0.3, screen=0.16, roof=0.16, rear=0.22, belt=0.55),
    "estate": dict(dims=(4.05, 1.63, 1.5), hood=0.25, screen=0.14, roof=0.46, rear=0.05, belt=0.55),
}
_ROUNDNESS = {"suv": (6.0, 9.0), "van": (6.5, 9.0), "hatchback": (2.8, 4.5), "coupe": (2.8, 4.5)}
# How often each type is drawn: the mix has KITTI's mean car size (h, w, l ~ 1.53, 1.63, 3.88 m).
TYPE_WEIGHTS = {"sedan": 0.25, "hatchback": 0.25, "suv": 0.12, "van": 0.08, "pickup": 0.05, "coupe": 0.1, "estate": 0.15}

_COLOURS = np.array([[0.85, 0.85, 0.86], [0.1, 0.1, 0.11], [0.55, 0.56, 0.58], [0.7, 0.08, 0.08], [0.1, 0.22, 0.55],
                     [0.92, 0.92, 0.9], [0.2, 0.35, 0.2], [0.75, 0.6, 0.2], [0.35, 0.2, 0.12], [0.3, 0.3, 0.33]])


@dataclass(frozen=True)
class CarParameters:
    """Everything that shapes one car. Lengths in metres, fractions of the length or height."""

    car_type: str
    length: float
    width: float
    height: float
    hood: float
    windscreen: float
    roof: float
    rear_window: float
    beltline: float  # fraction of the height where the windows start
    roundness: float  # superellipse exponent of the sections (2 = ellipse, 8 = box)
    tumblehome: float  # how much narrower the roof is than the beltline
    clearance: float
    wheel_radius: float
    colour: tuple

    @property
    def dimensions_hwl(self) -> tuple[float, float, float]:
        return (self.height, self.width, self.length)


def sample_parameters(rng: np.random.Generator, car_type: str | None = None) -> CarParameters:
    """Draw a car: type uniform over ``CAR_TYPES`` unless given; sizes spread like KITTI cars."""
    car_type = car_type or str(rng.choice(CAR_TYPES, p=[TYPE_WEIGHTS[t] for t in CAR_TYPES]))
    if car_type not in _TYPE_MEANS:
        raise ValueError(f"car_type must be one of {', '.join(CAR_TYPES)}, got {car_type!r}")
    mean = _TYPE_MEANS[car_type]
    length, width, height = (m * (1 + s * rng.standard_normal()) for m, s in zip(mean["dims"], (0.07, 0.04, 0.06)))

    def jitter(value, spread=0.15):
        return float(value * (1 + spread * rng.uniform(-1, 1)))

    clearance = float(rng.uniform(0.12, 0.2)) * (1.6 if car_type in ("suv", "pickup") else 1.0)
    colour = _COLOURS[rng.integers(len(_COLOURS))] * rng.uniform(0.85, 1.1) + rng.normal(0, 0.02, 3)
    return CarParameters(
        car_type=car_type, length=float(length), width=float(width), height=float(height),
        hood=jitter(mean["hood"]), windscreen=jitter(mean["screen"]), roof=jitter(mean["roof"]),
        rear_window=jitter(mean["rear"]), beltline=jitter(mean["belt"], 0.06),
        # SUVs and vans are boxy and upright, hatchbacks and coupes rounder.
        roundness=float(rng.uniform(*_ROUNDNESS.get(car_type, (3.0, 7.0)))), tumblehome=float(rng.uniform(0.05, 0.15)) * (0.5 if car_type in ("suv", "van") else 1.0),
        clearance=clearance, wheel_radius=float(rng.uniform(0.29, 0.36)) * (1.12 if car_type in ("suv", "pickup", "van") else 1.0),
        colour=tuple(float(c) for c in np.clip(colour, 0, 1)),
    )


def _roof_line(p: CarParameters, x: np.ndarray) -> np.ndarray:
    """Top height of the body at longitudinal positions x in [0, 1] (0 = rear, 1 = front)."""
    belt = p.beltline * p.height
    trunk = max(0.0, 1.0 - p.hood - p.windscreen - p.roof - p.rear_window)
    keys_x = np.cumsum([0.0, trunk, p.rear_window, p.roof, p.windscreen, p.hood])
    keys_x = keys_x / keys_x[-1]
    deck = belt + 0.06 * p.height
    if p.car_type == "pickup":
        keys_h = [belt, belt, p.height, p.height, belt + 0.05 * p.height, belt - 0.02 * p.height]
    else:
        keys_h = [deck * 0.97, deck, p.height, p.height * 0.99, belt + 0.08 * p.height, belt - 0.05 * p.height]
    return np.interp(x, keys_x, keys_h)


def _cabin_range(p: CarParameters) -> tuple[float, float]:
    trunk = max(0.0, 1.0 - p.hood - p.windscreen - p.roof - p.rear_window)
    total = trunk + p.rear_window + p.roof + p.windscreen + p.hood
    return trunk / total, (trunk + p.rear_window + p.roof + p.windscreen) / total


def _section(p: CarParameters, angle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Superellipse section in [-1, 1]^2 (lateral, vertical), angle 0 = right side middle."""
    exponent = 2.0 / p.roundness
    c, s = np.cos(angle), np.sin(angle)
    return np.sign(c) * np.abs(c) ** exponent, np.sign(s) * np.abs(s) ** exponent


def _body(p: CarParameters, stations: int, ring: int):
    x = 0.5 - 0.5 * np.cos(np.linspace(0, math.pi, stations))  # denser at the ends
    top = _roof_line(p, x)
    bottom = np.full_like(top, p.clearance)
    # Round the nose and tail in plan view and in height.
    end = np.clip(np.minimum(x, 1 - x) / 0.06, 0, 1) ** 0.5
    half_width = 0.5 * p.width * (0.93 + 0.07 * end)
    angle = np.linspace(0, 2 * math.pi, ring, endpoint=False)
    lateral, vertical = _section(p, angle)
    centre = 0.5 * (top + bottom)
    half_height = 0.5 * (top - bottom)
    ys = centre[:, None] + half_height[:, None] * vertical[None]
    belt = p.beltline * p.height
    above = np.clip((ys - belt) / np.maximum(top[:, None] - belt, 1e-3), 0, 1)
    zs = half_width[:, None] * lateral[None] * (1 - p.tumblehome * above)
    ys = bottom[:, None] + (ys - bottom[:, None]) * (0.94 + 0.06 * end[:, None])
    forward = (x - 0.5) * p.length
    verts = np.stack([np.broadcast_to(forward[:, None], ys.shape), ys, zs], -1).reshape(-1, 3)
    faces = []
    for i in range(stations - 1):
        for j in range(ring):
            a, b = i * ring + j, i * ring + (j + 1) % ring
            c, d = a + ring, b + ring
            faces += [[a, c, b], [b, c, d]]
    u = np.repeat(x, ring)
    v = 0.5 + 0.5 * np.tile(angle / (2 * math.pi), stations)  # the body is the image's upper half (v up)
    # The end caps get their own vertices and UVs, in the texture's cap regions (see
    # ``_paint``), so lights and plates are painted on the flat rear and front faces instead
    # of being smeared across a fan of body UVs.
    last = (stations - 1) * ring
    uv_parts = [np.stack([u, v], 1)]
    for first, front in ((0, False), (last, True)):
        base = len(verts)
        ring_verts = verts[first:first + ring]
        centre_vert = np.array([[forward[-1 if front else 0], centre[-1 if front else 0], 0.0]])
        verts = np.concatenate([verts, ring_verts, centre_vert])
        cap_uv = _cap_uv(p, np.concatenate([ring_verts, centre_vert]), front)
        uv_parts.append(cap_uv)
        middle = base + ring
        for j in range(ring):
            a, b = base + j, base + (j + 1) % ring
            faces.append([middle, b, a] if front else [middle, a, b])
    uv = np.concatenate(uv_parts)
    return verts, np.array(faces), uv


def _cap_uv(p: CarParameters, points: np.ndarray, front: bool) -> np.ndarray:
    """(N, 3) cap points (x along, y up, z lateral) -> (N, 2) texture (u, v) in the build's
    "texture" convention: u in the left (rear) or right (front) half, v in [0, 1) of the cap band."""
    lateral = np.clip(points[:, 2] / p.width + 0.5, 0, 1)
    height = np.clip(points[:, 1] / p.height, 0, 1)
    return np.stack([0.5 * lateral + (0.5 if front else 0.0), 0.25 * height], 1)


def _paint_cap(p: CarParameters, rows: int, cols: int, front: bool, glass: np.ndarray) -> np.ndarray:
    """(rows, cols, 3) float image of the rear or front face: row 0 at the car's full height,
    columns across its width (z from -w/2 to +w/2)."""
    heights = (1 - (np.arange(rows) + 0.5) / rows) * p.height
    lateral = ((np.arange(cols) + 0.5) / cols - 0.5) * p.width
    hh, ll = np.meshgrid(heights, np.abs(lateral), indexing="ij")
    belt = p.beltline * p.height
    image = np.ones((rows, cols, 3)) * np.array(p.colour) * 0.9
    lamp_band = (hh > belt - 0.17) & (hh < belt - 0.05)
    lamps = lamp_band & (ll > 0.27 * p.width) & (ll < 0.46 * p.width)
    if front:
        grille = (hh > belt - 0.2) & (hh < belt - 0.06) & (ll < 0.22 * p.width)
        image[grille] = [0.06, 0.06, 0.07]
        image[lamps] = [0.95, 0.93, 0.82]
        plate = (np.abs(hh - (p.clearance + 0.16)) < 0.06) & (ll < 0.2 * p.width)
    else:
        image[lamps] = [0.72, 0.04, 0.04]
        inner = lamp_band & (ll > 0.3 * p.width) & (ll < 0.36 * p.width)
        image[inner] = [0.9, 0.55, 0.1]  # indicator
        plate = (np.abs(hh - (0.5 * belt + 0.08)) < 0.06) & (ll < 0.2 * p.width)
    image[plate] = [0.92, 0.92, 0.9]
    image[hh > belt + 0.04] = glass  # the top of a tall (van, SUV) end reaches the window line
    image[hh < p.clearance + 0.14] *= 0.35  # bumper's lower edge, dark
    return image


def _paint(p: CarParameters, rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Texture (size, size, 3) uint8. Image rows from the top: the body in its (u, v) (upper
    half), then tyres (left) and hubs (right), then the rear (left) and front (right) faces."""
    body_rows = size // 2
    u = (np.arange(size) + 0.5) / size
    v = (np.arange(body_rows) + 0.5) / body_rows
    uu, vv = np.meshgrid(u, v)
    lateral, vertical = _section(p, vv * 2 * math.pi)
    top = _roof_line(p, uu)
    height = p.clearance + (0.5 + 0.5 * vertical) * (top - p.clearance)
    colour = np.ones((body_rows, size, 3)) * np.array(p.colour)
    colour *= (0.92 + 0.08 * vertical)[..., None]  # a little shading baked in
    front_cabin, rear_cabin = _cabin_range(p)
    belt = p.beltline * p.height
    window = (height > belt + 0.04) & (height < top - 0.03) & (uu > front_cabin + 0.01) & (uu < rear_cabin - 0.01)
    glass = np.array([0.08, 0.1, 0.13]) + 0.05 * rng.uniform()
    colour[window] = glass
    # Side lights wrapping round the corners, a little way along the body from each end.
    lights_height = np.abs(height - (belt - 0.11)) < 0.06
    side = np.abs(lateral) > 0.55
    colour[lights_height & side & (uu > 0.975)] = [0.95, 0.93, 0.82]
    colour[lights_height & side & (uu < 0.025)] = [0.72, 0.04, 0.04]
    colour[(height < p.clearance + 0.12)] *= 0.35  # dark sills and bumpers' lower edge
    image = np.zeros((size, size, 3))
    image[:body_rows] = colour
    band = size // 4
    image[body_rows:body_rows + band, : size // 2] = [0.04, 0.04, 0.04]  # tyres
    image[body_rows:body_rows + band, size // 2:] = [0.6, 0.6, 0.62]  # hubs
    image[body_rows + band:, : size // 2] = _paint_cap(p, size - body_rows - band, size // 2, False, glass)
    image[body_rows + band:, size // 2:] = _paint_cap(p, size - body_rows - band, size // 2, True, glass)
    image += rng.normal(0, 0.01, image.shape)
    return (np.clip(image, 0, 1) * 255).astype(np.uint8)


def build_car(p: CarParameters, rng: np.random.Generator, stations: int = 48, ring: int = 32) -> trimesh.Trimesh:
    """One textured mesh (body and wheels) in ShapeNet v2 axes (up +Y, front -Z), metres,
    bottom of the wheels at y = 0, centred in x and z."""
    verts, faces, uv = _body(p, stations, ring)
    parts_v, parts_f, parts_uv = [verts], [faces], [uv]
    offset = len(verts)
    wheelbase = p.length * (0.6 if p.car_type != "van" else 0.64)
    tyre_width = 0.2 + 0.03 * p.width
    for x_sign in (-1, 1):
        for z_sign in (-1, 1):
            for radius, width, u_coord in ((p.wheel_radius, tyre_width, 0.25), (0.62 * p.wheel_radius, tyre_width + 0.02, 0.75)):
                cyl = trimesh.creation.cylinder(radius=radius, height=width, sections=20)  # axis along z: lateral
                centre = [x_sign * wheelbase / 2, p.wheel_radius, z_sign * (p.width / 2 - tyre_width / 2 + 0.02)]
                cyl.apply_translation(centre)
                parts_v.append(cyl.vertices)
                parts_f.append(cyl.faces + offset)
                parts_uv.append(np.tile([[u_coord, 0.375]], (len(cyl.vertices), 1)))
                offset += len(cyl.vertices)
    verts = np.concatenate(parts_v)
    # Build frame: x forward, y up, z to the right; ShapeNet v2: front -Z, up +Y, left -X.
    v2 = np.stack([verts[:, 2], verts[:, 1], -verts[:, 0]], 1)
    # (x, y, z) -> (z, y, -x) is a rotation, so the winding stays outward.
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
