import json

import numpy as np
import pytest
import trimesh

from data_tools.make_cars import write_car
from data_tools.make_cars_cli import main as make_cars_main
from data_tools.procedural_car import CAR_TYPES, build_car, random_car, sample_parameters
from data_tools.render_views_cli import main as render_views_main
from data_tools.shapenet import ModelError, iter_models, list_models, load_model
from data_tools.views import ViewSettings, look_at, render_views


@pytest.mark.parametrize("car_type", CAR_TYPES)
def test_every_car_type_is_closed_and_upright(car_type):
    rng = np.random.default_rng(3)
    params = sample_parameters(rng, car_type)
    mesh = build_car(params, rng)
    # The end caps carry their own UVs, so their rim vertices are copies: closed is a property
    # of the positions, checked after merging coincident vertices.
    geometry = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    geometry.merge_vertices(merge_tex=True, merge_norm=True)
    parts = geometry.split(only_watertight=False)
    assert len(parts) == 11  # body, two mirrors, four tyres with hubs
    assert all(p.is_watertight and p.volume > 0 for p in parts)
    # The overall width is mirror to mirror (the mesh's box), and follows the parameters.
    assert extent_of(mesh)[0] == pytest.approx(params.width, rel=1e-6)
    assert mesh.bounds[0, 1] == pytest.approx(0.0, abs=1e-6)  # wheels on the ground, +Y up
    extent = mesh.extents
    assert extent[2] > extent[0] and extent[2] > extent[1]  # length along Z (ShapeNet v2)
    assert mesh.visual.uv.shape == (len(mesh.vertices), 2)


def extent_of(mesh):
    return mesh.vertices.max(0) - mesh.vertices.min(0)


def test_every_car_has_the_same_topology():
    # One topology for the whole family: benchmarks batch the cars through one renderer call.
    faces = [random_car(seed, car_type)[1].faces for seed, car_type in enumerate(CAR_TYPES)]
    assert all(np.array_equal(f, faces[0]) for f in faces)


def test_glass_is_painted_above_the_beltline_and_body_colour_below():
    """Known answer on the texture: side-window texels are dark glass, door texels body colour."""
    rng = np.random.default_rng(5)
    params = sample_parameters(rng, "sedan")
    params = type(params)(**{**params.__dict__, "colour": (0.9, 0.9, 0.9)})
    mesh = build_car(params, rng)
    image = np.asarray(mesh.visual.material.image.convert("RGB")).astype(float) / 255
    verts, uv = np.asarray(mesh.vertices), np.asarray(mesh.visual.uv)
    # Vertices on the right side (v2 x = build z > 0) in the middle of the car's length,
    # behind the mirrors.
    middle = np.abs(verts[:, 2]) < 0.05 * params.length
    side = middle & (verts[:, 0] > 0.3 * params.width)
    belt = params.beltline * params.height
    size = image.shape[0]

    def colour_at(index):
        u, v = uv[index]
        return image[min(int((1 - v) * size), size - 1), min(int(u * size), size - 1)]

    window = [i for i in np.where(side)[0][:2000] if belt + 0.08 < verts[i, 1] < params.height - 0.1]
    door = [i for i in np.where(side)[0][:2000] if 0.45 < verts[i, 1] < belt - 0.08]
    assert window and door
    assert all(colour_at(i).mean() < 0.2 for i in window)
    assert all(colour_at(i).mean() > 0.6 for i in door)


def test_sheet_order_puts_one_car_of_each_type_first(tmp_path):
    from data_tools.make_cars import sheet_order

    folders = []
    for index, kind in enumerate(["sedan", "sedan", "van", "city", "van"]):
        folder = tmp_path / f"m{index}"
        (folder / "models").mkdir(parents=True)
        (folder / "models" / "model_normalized.json").write_text(json.dumps({"type": kind}))
        folders.append(folder)
    ordered = sheet_order(folders + [tmp_path / "unreadable"])
    assert [f.name for f in ordered] == ["m3", "m0", "m2", "m1", "m4", "unreadable"]  # city, sedan, van first


@pytest.mark.slow
def test_sizes_spread_like_kitti_and_generation_is_deterministic():
    dims = np.array([random_car(seed)[0].dimensions_hwl for seed in range(200)])
    assert dims.mean(0) == pytest.approx([1.53, 1.63, 3.88], abs=0.12)
    assert 0.25 < dims[:, 2].std() < 0.6
    a, b = random_car(7)[1], random_car(7)[1]
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.visual.material.image, b.visual.material.image)
    with pytest.raises(ValueError, match="car_type must be one of"):
        sample_parameters(np.random.default_rng(0), "tank")


def _write_marker(path, up, front, left):
    """A lopsided mesh: a long nose along ``front``, a fin along ``up``, a bump to ``left``."""
    verts = np.array([np.zeros(3), 2.0 * front, 0.5 * up, 0.3 * left, -0.2 * front - 0.1 * left, -0.1 * up])
    mesh = trimesh.convex.convex_hull(verts)
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh.export(path)


@pytest.mark.parametrize(
    "layout, up, front, left",
    [
        ("v2", [0, 1, 0], [0, 0, -1], [-1, 0, 0]),
        ("v1", [0, 1, 0], [1, 0, 0], [0, 0, -1]),
    ],
)
def test_canonical_frame_of_shapenet_layouts(tmp_path, layout, up, front, left):
    up, front, left = (np.array(v, dtype=float) for v in (up, front, left))
    folder = tmp_path / "02958343" / "m1"
    _write_marker(folder / ("models/model_normalized.obj" if layout == "v2" else "model.obj"), up, front, left)
    source = trimesh.load(folder / ("models/model_normalized.obj" if layout == "v2" else "model.obj"), process=False)
    model = load_model(folder)
    assert model.source == f"shapenet-{layout}"
    # The documented frame: x forward, y down, z left; box centred; longest side 1.
    rotation = np.stack([front, -up, left])
    expected = source.vertices @ rotation.T
    expected = (expected - (expected.max(0) + expected.min(0)) / 2) / (expected.max(0) - expected.min(0)).max()
    got = model.meshes[0].vertices
    order = lambda v: v[np.lexsort(np.round(v, 9).T)]
    assert np.allclose(order(got), order(expected))
    assert np.linalg.det(rotation) == pytest.approx(1.0)  # a rotation: winding stays outward
    nose = got[np.argmax(got[:, 0])]
    assert nose[0] == pytest.approx(got[:, 0].max()) and abs(nose[2]) < 0.2


def test_genuine_shapenet_v1_and_gazebo_models(shared_dir):
    v1 = load_model(shared_dir / "meshes" / "shapenet_v1_noncar" / "demo_render" / "sample_model")
    assert v1.source == "shapenet-v1" and v1.metric_dimensions is None
    textured = [m for m in v1.meshes if isinstance(m.visual, trimesh.visual.TextureVisuals)]
    assert textured and all(m.visual.material.image is not None for m in textured)
    assert (v1.bounds[1] - v1.bounds[0]).max() == pytest.approx(1.0)
    folders = list_models(shared_dir / "meshes" / "gazebo_cars", synset=None)
    errors = []
    models = list(iter_models(folders, errors))
    assert len(models) == 7 and not errors
    for model in models:
        h, w, length = model.metric_dimensions
        assert 1.3 < h < 3.2 and 1.5 < w < 3.2 and 3.5 < length < 8.0, model.model_id
        assert length == max(h, w, length)  # length along canonical x


def test_broken_models_are_reported_and_skipped(tmp_path):
    root = tmp_path / "02958343"
    (root / "nofile").mkdir(parents=True)
    (root / "noface").mkdir()
    (root / "noface" / "model.obj").write_text("v 0 0 0\nv 1 0 0\n")
    (root / "nan").mkdir()
    (root / "nan" / "model.obj").write_text("v 0 0 nan\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (root / "badtex" / "models").mkdir(parents=True)
    (root / "badtex" / "models" / "model_normalized.obj").write_text(
        "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nusemtl a\nf 1/1 2/2 3/3\n"
    )
    (root / "badtex" / "models" / "m.mtl").write_text("newmtl a\nmap_Kd t.png\n")
    (root / "badtex" / "models" / "t.png").write_bytes(b"not a png")
    write_car(tmp_path, 0, 0)
    errors = []
    models = list(iter_models(list_models(tmp_path), errors))
    assert [m.source for m in models] == ["shapenet-v2"]
    reasons = dict(errors)
    assert set(reasons) == {"nofile", "noface", "nan", "badtex"}
    assert "nofile: no models/model_normalized.obj" in reasons["nofile"]
    assert "no faces" in reasons["noface"] and "non-finite" in reasons["nan"]
    with pytest.raises(ModelError, match="^nofile"):
        load_model(root / "nofile")


def test_written_car_keeps_its_metric_size(tmp_path):
    folder = write_car(tmp_path, 5, 2)
    info = json.loads((folder / "models" / "model_normalized.json").read_text())
    model = load_model(folder)
    assert np.allclose(model.metric_dimensions, info["metric_dimensions_hwl"])
    size = model.bounds[1] - model.bounds[0]
    assert size[0] == pytest.approx(1.0)  # length is the longest side
    assert size[1] / size[0] == pytest.approx(
        info["metric_dimensions_hwl"][0] / info["metric_dimensions_hwl"][2], rel=1e-6
    )


def test_look_at_and_box_depth():
    pose = look_at(0.0, 0.0, 10.0)  # in front of the car, level
    assert np.allclose(pose[:3, :3] @ np.array([1.0, 0, 0]), [0, 0, -1])  # the nose points at the camera
    assert np.allclose(pose[:3, :3] @ np.array([0, 0, 1.0]), [1, 0, 0])  # the car's left is image right
    assert np.allclose((pose @ np.array([0, 0, 0, 1.0]))[:3], [0, 0, 10])
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    from data_tools.shapenet import CarModel

    model = CarModel("box", "test", (box,), np.array([3.0, 3.0, 3.0]))  # 3 m cube
    settings = ViewSettings(size=32, azimuth=(0, 0), elevation=(0, 0), distance=(3.88 * 4, 3.88 * 4))
    views = render_views(model, settings, 1, np.random.default_rng(0))
    # Camera 12 m from the centre of a 3 m cube: its face is 10.5 m away.
    assert views["depth"][0, 15:17, 15:17] == pytest.approx(np.full((2, 2), 10.5), abs=1e-3)
    assert np.array_equal(views["alpha"][0] > 0, views["depth"][0] > 0)
    assert views["rgb"].shape == (1, 32, 32, 3) and views["K"].shape == (1, 3, 3)


def test_make_cars_and_render_views_commands(tmp_path, capsys):
    assert make_cars_main(["--out", str(tmp_path / "cars"), "--count", "3", "--seed", "1", "--sheet", "3"]) == 0
    sheet = tmp_path / "cars" / "contact_sheet.png"
    assert sheet.stat().st_size > 1000
    first = sorted((tmp_path / "cars").rglob("model_normalized.obj"))
    assert len(first) == 3
    bytes_before = [p.read_bytes() for p in first]
    assert make_cars_main(["--out", str(tmp_path / "again"), "--count", "3", "--seed", "1", "--sheet", "0"]) == 0
    assert [p.read_bytes() for p in sorted((tmp_path / "again").rglob("model_normalized.obj"))] == bytes_before
    (tmp_path / "cars" / "02958343" / "broken").mkdir()
    args = [
        "--models",
        str(tmp_path / "cars"),
        "--out",
        str(tmp_path / "views"),
        "--views",
        "2",
        "--size",
        "32",
        "--workers",
        "1",
    ]
    assert render_views_main(args) == 0
    out = capsys.readouterr().out
    assert "skipped 1 models" in out and "broken" in out
    files = sorted((tmp_path / "views").glob("*.npz"))
    assert len(files) == 3 and not list((tmp_path / "views").glob(".*"))
    data = np.load(files[0])
    assert data["rgb"].shape == (2, 32, 32, 3) and data["depth"].dtype == np.float32
    assert (data["alpha"] > 0).mean() > 0.05
    index = json.loads((tmp_path / "views" / "index.json").read_text())
    assert index["format_version"] == 1 and "broken" in index["skipped"]
    assert render_views_main(args) == 0
    assert "3 already done, 1 to render" in capsys.readouterr().out
    assert render_views_main(["--models", str(tmp_path / "nothing"), "--out", str(tmp_path / "v2")]) == 2


@pytest.mark.slow
def test_render_views_in_parallel_processes(tmp_path):
    for index in range(2):
        write_car(tmp_path / "cars", 3, index)
    args = [
        "--models",
        str(tmp_path / "cars"),
        "--out",
        str(tmp_path / "views"),
        "--views",
        "1",
        "--size",
        "24",
        "--workers",
        "2",
    ]
    assert render_views_main(args) == 0
    assert len(list((tmp_path / "views").glob("*.npz"))) == 2


def test_obj_with_a_latin1_byte_is_read(tmp_path):
    from data_tools.shapenet import load_model

    folder = write_car(tmp_path / "cars", 5, 0)
    obj = next(folder.rglob("model_normalized.obj"))
    data = obj.read_bytes()
    obj.write_bytes(b"# mod\xe8le de voiture (Latin-1)\n" + data)  # not valid UTF-8
    model = load_model(obj.parents[1])
    assert sum(len(m.faces) for m in model.meshes) > 100


def test_contact_sheet_survives_a_corrupted_model(tmp_path, capsys):
    from data_tools.make_cars_cli import main as make_cars_main

    assert make_cars_main(["--out", str(tmp_path), "--count", "3", "--seed", "2", "--sheet", "0"]) == 0
    broken = sorted((tmp_path / "02958343").iterdir())[1] / "models" / "model_normalized.obj"
    broken.write_bytes(b"v 0 0 0\nf 1 2 3\n\x00\x00garbage")
    assert make_cars_main(["--out", str(tmp_path), "--count", "3", "--seed", "2", "--sheet", "3"]) == 0
    assert (tmp_path / "contact_sheet.png").is_file()
    assert "could not be drawn" in capsys.readouterr().err


def test_rear_view_shows_two_tail_lights_and_a_plate(tmp_path):
    from data_tools.shapenet import load_model
    from data_tools.views import ViewSettings, render_views

    folder = write_car(tmp_path / "cars", 11, 0)
    model = load_model(folder)
    settings = ViewSettings(
        size=96,
        azimuth=(180.0, 180.0),
        elevation=(5.0, 5.0),
        distance=(6.0, 6.0),
        light_intensity=(5.0, 5.0),
        ambient=(1.0, 1.0),
    )
    view = render_views(model, settings, 1, np.random.default_rng(0))
    rgb = view["rgb"][0].astype(float)
    red = (rgb[..., 0] > 110) & (rgb[..., 1] < 60) & (rgb[..., 2] < 60)
    cols = np.nonzero(red)[1]
    assert red.sum() >= 6
    # One lamp each side of the centre line, not a smear across the middle.
    assert (cols < 44).sum() >= 3 and (cols > 51).sum() >= 3 and (np.abs(cols - 47.5) < 6).sum() == 0
    white = (rgb.min(-1) > 200) & (view["alpha"][0] > 0)
    assert white.sum() >= 3  # the plate
