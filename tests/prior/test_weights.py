import json
import pickle

import pytest
import torch

from prior.decoder import Decoder, DecoderConfig
from prior.weights import WeightsError, load_decoder, save_decoder

SMALL = DecoderConfig(grid_size=5, texture_size=8, texture_widths=(4, 4), shape_widths=(16,))


def test_round_trip_gives_the_same_decoder(tmp_path, generator):
    decoder = Decoder(SMALL)
    with torch.no_grad():
        decoder.base.add_(0.1)
    path = save_decoder(decoder, tmp_path / "d.safetensors", {"step": 3})
    loaded = load_decoder(path)
    z, t = torch.randn(2, 8, generator=generator), torch.randn(2, 8, generator=generator)
    a, b = decoder(z, t), loaded(z, t)
    assert torch.equal(a.verts, b.verts) and torch.equal(a.textures, b.textures)
    assert loaded.config == SMALL and loaded.info == {"step": 3}
    assert json.loads((tmp_path / "d.json").read_text())["config"]["texture_size"] == 8


def test_truncated_file(tmp_path):
    path = save_decoder(Decoder(SMALL), tmp_path / "d.safetensors")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(WeightsError, match=r"d.safetensors: not a readable safetensors file"):
        load_decoder(path)


def test_pickle_renamed_safetensors(tmp_path):
    path = save_decoder(Decoder(SMALL), tmp_path / "d.safetensors")
    torch.save(Decoder(SMALL).state_dict(), path)
    with pytest.raises(WeightsError, match="is a pickle / torch.save file, not safetensors"):
        load_decoder(path)
    path.write_bytes(pickle.dumps({"a": 1}))
    with pytest.raises(WeightsError, match="is a pickle"):
        load_decoder(path)


def test_a_header_whose_length_starts_with_0x80_is_still_safetensors(tmp_path):
    # This architecture's safetensors header is 896 = 0x380 bytes long: its first byte is
    # pickle's protocol mark, 0x80, and the file must still load.
    small = DecoderConfig(grid_size=4, texture_size=8, texture_widths=(4, 4), shape_widths=(8,))
    path = save_decoder(Decoder(small), tmp_path / "d.safetensors")
    assert path.read_bytes()[:1] == b"\x80"
    assert load_decoder(path).config == small


def test_other_architecture(tmp_path):
    path = save_decoder(Decoder(SMALL), tmp_path / "d.safetensors")
    meta = json.loads((tmp_path / "d.json").read_text())
    meta["config"]["shape_widths"] = [32]
    (tmp_path / "d.json").write_text(json.dumps(meta))
    with pytest.raises(
        WeightsError, match=r"tensor shape_net.0.bias is \(16,\), the config.s architecture needs \(32,\)"
    ):
        load_decoder(path)


def test_missing_config_and_missing_file(tmp_path):
    path = save_decoder(Decoder(SMALL), tmp_path / "d.safetensors")
    (tmp_path / "d.json").unlink()
    with pytest.raises(WeightsError, match="its config d.json is missing"):
        load_decoder(path)
    with pytest.raises(WeightsError, match="no such weights file"):
        load_decoder(tmp_path / "none.safetensors")
    with pytest.raises(ValueError, match="must end in .safetensors"):
        save_decoder(Decoder(SMALL), tmp_path / "d.pt")
