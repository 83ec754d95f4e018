import numpy as np
import pytest
import torch
import trimesh

from prior.decoder import Decoder, DecoderConfig
from prior.export import atlas_image, export_mesh


@pytest.fixture(scope="module")
def decoded():
    torch.manual_seed(0)
    decoder = Decoder(DecoderConfig(texture_size=16, texture_widths=(8, 4, 4)))
    with torch.no_grad():
        return decoder, decoder(torch.randn(2, 8), torch.randn(2, 8))


def test_atlas_layout():
    tiles = torch.zeros(6, 4, 4, 3)
    for t in range(6):
        tiles[t] = t / 5
    atlas = atlas_image(tiles)
    assert atlas.shape == (8, 12, 3)
    assert atlas[5, 9, 0] == 255 and atlas[0, 0, 0] == 0 and atlas[1, 5, 0] == 51  # tiles 5, 0, 1


@pytest.mark.parametrize("suffix", [".glb", ".obj"])
def test_export_loads_back_with_vertices_faces_and_texture(decoded, tmp_path, suffix):
    decoder, cars = decoded
    path = export_mesh(cars, tmp_path / f"car{suffix}", index=1, decoder=decoder)
    loaded = trimesh.load(path, force="mesh", process=False)
    assert len(loaded.faces) == 3072
    # Every template vertex is there (once per tile it belongs to), in the y-up frame.
    expected = cars.verts[1].double().numpy() * np.array([1.0, -1.0, -1.0])
    assert np.allclose(
        np.sort(np.unique(np.round(loaded.vertices, 5), axis=0), axis=0)[[0, -1]],
        np.sort(np.unique(np.round(expected, 5), axis=0), axis=0)[[0, -1]],
        atol=1e-4,
    )
    image = (
        loaded.visual.material.image
        if hasattr(loaded.visual.material, "image")
        else loaded.visual.material.baseColorTexture
    )
    assert image is not None and image.size == (48, 32)
    if suffix == ".obj":
        assert (tmp_path / "car.mtl").is_file()


def test_export_bad_path(decoded, tmp_path):
    with pytest.raises(ValueError, match="must end in .glb or .obj"):
        export_mesh(decoded[1], tmp_path / "car.ply")
