"""Released decoder weights: safetensors plus a JSON config beside them; nothing is unpickled.

``save_decoder(decoder, path, info)`` writes ``path`` (``.safetensors``) and ``path`` with the
suffix ``.json``: ``{"format": "monodr-decoder", "format_version": 1, "config": {...},
"info": {...}}`` where ``config`` is a ``DecoderConfig`` and ``info`` says what it was trained
on. ``load_decoder(path=None)`` rebuilds the decoder from those two files alone (no encoder,
no training code) and defaults to the bundled CPU-size prior in ``prior/weights/``.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from .decoder import Decoder, DecoderConfig

FORMAT = "monodr-decoder"
FORMAT_VERSION = 1
BUNDLED = Path(__file__).resolve().parent / "weights" / "decoder_cpu.safetensors"


class WeightsError(ValueError):
    """A weights file that cannot be used; the message says which file and why."""


def config_path(path: Path) -> Path:
    return Path(path).with_suffix(".json")


def save_weights(
    module: torch.nn.Module, path: str | Path, format: str, config: dict, info: dict | None = None
) -> Path:
    """Write ``module``'s tensors (float32, CPU) to ``path`` (``.safetensors``) and the JSON
    ``{format, format_version 1, config, info}`` beside it, both atomically; returns ``path``."""
    from safetensors.torch import save

    from data_tools.command_line import atomic_write_bytes, atomic_write_text

    path = Path(path)
    if path.suffix != ".safetensors":
        raise ValueError(f"path must end in .safetensors, got {path}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().to("cpu", torch.float32).contiguous() for k, v in module.state_dict().items()}
    meta = {"format": format, "format_version": FORMAT_VERSION, "config": config, "info": info or {}}
    atomic_write_bytes(path, save(tensors, metadata={"format": format}))
    atomic_write_text(config_path(path), json.dumps(meta, indent=1))
    return path


def save_decoder(decoder: Decoder, path: str | Path, info: dict | None = None) -> Path:
    """Write the decoder's weights and config atomically; returns the ``.safetensors`` path."""
    return save_weights(decoder, path, FORMAT, decoder.config.to_dict(), info)


def read_config(path: str | Path, format: str = FORMAT, version: int = FORMAT_VERSION) -> dict:
    """The JSON beside a weights file, checked to be ``format`` at ``version``; ``WeightsError``
    if missing or malformed."""
    meta_path = config_path(Path(path))
    if not meta_path.is_file():
        raise WeightsError(
            f"{path}: its config {meta_path.name} is missing (weights need the JSON written beside them)"
        )
    try:
        meta = json.loads(meta_path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise WeightsError(f"{meta_path}: not valid JSON ({error})") from None
    if not isinstance(meta, dict) or meta.get("format") != format:
        raise WeightsError(
            f"{meta_path}: not a {format} config (format {meta.get('format') if isinstance(meta, dict) else None!r})"
        )
    if meta.get("format_version") != version:
        raise WeightsError(f"{meta_path}: format version {meta.get('format_version')!r}, this monodr reads {version}")
    return meta


def check_safetensors(path: Path, bundled_hint: str | None = None) -> None:
    """``WeightsError`` unless ``path`` is a file that may be safetensors: missing (with
    ``bundled_hint`` saying how to make a missing bundled file), or a pickle / torch.save file."""
    if not path.is_file():
        hint = f" (the bundled file is not installed: {bundled_hint})" if bundled_hint else ""
        raise WeightsError(f"{path}: no such weights file{hint}")
    with open(path, "rb") as handle:
        head = handle.read(16)
    # A safetensors file opens with its header's length (8 bytes, little-endian) and then "{";
    # only without that is a leading 0x80 (pickle's protocol mark) or "PK" (torch.save's zip)
    # a sign of a foreign file: a header 896 bytes long also starts with 0x80.
    if head[8:9] != b"{" and (head[:1] == b"\x80" or head[:2] == b"PK"):
        raise WeightsError(
            f"{path}: is a pickle / torch.save file, not safetensors; monodr loads released weights only from "
            "safetensors"
        )


def load_net(
    path: Path, format: str, make, label: str, hint: str | None, device: str | torch.device
) -> torch.nn.Module:
    """A small net from a weights file written by ``save_weights``: ``make(config dict)`` builds
    it (raising ``KeyError``, ``TypeError`` or ``ValueError`` for a bad config), its tensors are
    loaded, and it is returned in eval mode on ``device``. ``WeightsError`` (one line, naming the
    file and ``label``, e.g. "heading-net") for a missing, foreign or mismatched file; ``hint``
    says how to make a missing bundled file."""
    from safetensors.torch import load_file

    check_safetensors(path, hint)
    meta = read_config(path, format, FORMAT_VERSION)
    try:
        net = make(meta["config"])
    except (KeyError, TypeError, ValueError) as error:
        raise WeightsError(f"{config_path(path)}: bad {label} config ({error})") from None
    try:
        tensors = load_file(str(path))
    except Exception as error:  # safetensors' own errors and OSError: an unreadable file
        raise WeightsError(f"{path}: not a readable safetensors file ({str(error).splitlines()[0]})") from None
    try:
        net.load_state_dict(tensors)
    except RuntimeError as error:
        raise WeightsError(
            f"{path}: tensors do not match the {label} architecture ({str(error).splitlines()[0]})"
        ) from None
    return net.to(device).eval()


def load_decoder(path: str | Path | None = None, device: str | torch.device = "cpu") -> Decoder:
    """Build a ``Decoder`` from a released weights file (default: the bundled CPU-size prior).

    Raises ``WeightsError`` (one line, naming the file) for a missing, truncated or foreign
    file, or one whose tensors do not fit the architecture its config describes.

    Example:
        >>> decoder = load_decoder()  # the bundled prior
        >>> decoder.config.latent_size, decoder.config.texture_size
        (8, 16)
        >>> load_decoder("no/such.safetensors")
        Traceback (most recent call last):
        ...
        prior.weights.WeightsError: no/such.safetensors: no such weights file
    """
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    path = Path(path) if path is not None else BUNDLED
    check_safetensors(path, "train one with train-prior" if path == BUNDLED else None)
    meta = read_config(path)
    try:
        config = DecoderConfig.from_dict(meta["config"])
    except (KeyError, TypeError, ValueError) as error:
        raise WeightsError(f"{config_path(path)}: bad decoder config ({error})") from None
    try:
        tensors = load_file(str(path))
    except (SafetensorError, OSError, ValueError, RuntimeError) as error:
        raise WeightsError(f"{path}: not a readable safetensors file ({str(error).splitlines()[0]})") from None
    decoder = Decoder(config)
    expected = decoder.state_dict()
    missing = sorted(set(expected) - set(tensors))
    unexpected = sorted(set(tensors) - set(expected))
    if missing or unexpected:
        raise WeightsError(
            f"{path}: tensors do not match the decoder architecture "
            f"(missing {missing[:3]}, unexpected {unexpected[:3]})"
        )
    for name, value in tensors.items():
        if value.shape != expected[name].shape:
            raise WeightsError(
                f"{path}: tensor {name} is {tuple(value.shape)}, the config's architecture needs "
                f"{tuple(expected[name].shape)}"
            )
    decoder.load_state_dict(tensors)
    decoder.info = meta.get("info", {})  # type: ignore[attr-defined]
    return decoder.to(device).eval()
