"""TrajICL checkpoints: one safetensors file, weights plus JSON metadata in its header (no pickle).

Header metadata (all strings, as safetensors requires):

- ``format``: ``"trajicl"``; ``format_version``: an integer, bumped when the layout changes;
- ``config``: the resolved TrajICLConfig as JSON (the model is rebuilt from it);
- ``meta``: free JSON from the caller (training info: stage, step, data, seed, ...).

Any problem reading a file (missing, not safetensors, wrong format, bad config, missing or
unexpected tensors, wrong shapes) raises UserError naming the file and what is wrong.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors import safe_open
from safetensors.torch import save_file

from testbed.errors import UserError
from testbed.predict.trajicl.config import TrajICLConfig
from testbed.predict.trajicl.model import TrajICL

__all__ = ["save_checkpoint", "load_checkpoint", "read_checkpoint_header", "FORMAT", "FORMAT_VERSION",
           "save_tensors", "load_tensors"]

FORMAT = "trajicl"
FORMAT_VERSION = 1


def save_tensors(path: str | Path, tensors: dict[str, torch.Tensor], header: dict[str, Any]) -> None:
    """Write tensors + a JSON-able header (each value JSON-encoded) atomically (tmp file + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    metadata = {key: json.dumps(value) for key, value in header.items()}
    tensors = {name: t.detach().contiguous().cpu() for name, t in tensors.items()}
    tmp = path.with_name(path.name + ".tmp")
    save_file(tensors, str(tmp), metadata=metadata)
    tmp.replace(path)


def load_tensors(path: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Read a file written by ``save_tensors``: (tensors, decoded header); UserError on any problem."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: checkpoint file not found")
    try:
        with safe_open(str(path), framework="pt") as handle:
            raw = handle.metadata() or {}
            tensors = {name: handle.get_tensor(name) for name in handle.keys()}
    except Exception as err:  # safetensors raises several types for damaged files
        raise UserError(f"{path}: not a readable safetensors file ({type(err).__name__}: {err})") from None
    header = {}
    for key, value in raw.items():
        try:
            header[key] = json.loads(value)
        except json.JSONDecodeError:
            raise UserError(f"{path}: header field {key!r} is not valid JSON") from None
    return tensors, header


def read_checkpoint_header(path: str | Path) -> dict[str, Any]:
    """The decoded header of a TrajICL checkpoint, checked for format and version (weights not built)."""
    _, header = load_tensors(path)
    _check_format(path, header)
    return header


def _check_format(path: str | Path, header: dict[str, Any]) -> None:
    if header.get("format") != FORMAT:
        raise UserError(f"{path}: not a TrajICL checkpoint (header format={header.get('format')!r}, expected {FORMAT!r})")
    version = header.get("format_version")
    if not isinstance(version, int) or version > FORMAT_VERSION or version < 1:
        raise UserError(f"{path}: unsupported checkpoint format_version {version!r} (this code reads 1..{FORMAT_VERSION})")
    if "config" not in header:
        raise UserError(f"{path}: checkpoint header has no 'config'")


def save_checkpoint(path: str | Path, model: TrajICL, meta: dict[str, Any] | None = None) -> None:
    """Write ``model``'s weights, its resolved config and ``meta`` (JSON-able) to ``path``."""
    header = {"format": FORMAT, "format_version": FORMAT_VERSION, "config": model.config.to_dict(),
              "meta": meta or {}}
    try:
        json.dumps(header)
    except TypeError as err:
        raise UserError(f"{path}: checkpoint meta is not JSON-serialisable: {err}") from None
    save_tensors(path, model.state_dict(), header)


def load_checkpoint(path: str | Path, *, expect_config: TrajICLConfig | None = None) -> tuple[TrajICL, dict[str, Any]]:
    """Rebuild the model saved at ``path``: returns ``(model in eval mode, meta)``.

    expect_config: when given, the file's config must equal it (UserError listing the differing fields).
    """
    tensors, header = load_tensors(path)
    _check_format(path, header)
    config = TrajICLConfig.from_dict(header["config"], source=f"{path} (config)")
    if expect_config is not None and config != expect_config:
        ours, theirs = expect_config.to_dict(), config.to_dict()
        diff = {k: (theirs[k], ours[k]) for k in ours if ours[k] != theirs[k]}
        raise UserError(f"{path}: checkpoint config differs from the expected one (field: (file, expected)): {diff}")
    # Shapes first, on the meta device (no memory): a header asking for d_ffn = 1e12 must fail
    # here, by comparison with the tensors in the file, not by allocating them.
    try:
        with torch.device("meta"):
            expected = TrajICL(config).state_dict()
    except (RuntimeError, ValueError, TypeError, OverflowError, MemoryError) as err:
        raise UserError(f"{path}: its config does not describe a buildable model ({type(err).__name__}: "
                        f"{str(err).splitlines()[0] if str(err) else ''})") from None
    missing = sorted(set(expected) - set(tensors))
    unexpected = sorted(set(tensors) - set(expected))
    if missing or unexpected:
        raise UserError(f"{path}: checkpoint tensors do not match its config: missing {missing[:5]}"
                        f"{'...' if len(missing) > 5 else ''}, unexpected {unexpected[:5]}"
                        f"{'...' if len(unexpected) > 5 else ''}")
    for name, value in expected.items():
        if tensors[name].shape != value.shape or tensors[name].dtype != value.dtype:
            raise UserError(f"{path}: tensor {name!r} has shape {tuple(tensors[name].shape)} {tensors[name].dtype}, "
                            f"expected {tuple(value.shape)} {value.dtype}")
        if value.is_floating_point() and not bool(torch.isfinite(tensors[name]).all()):
            raise UserError(f"{path}: tensor {name!r} holds NaN or infinite values")
    model = TrajICL(config)  # the file's tensors have exactly these shapes: bounded by its size
    model.load_state_dict(tensors)
    model.eval()
    meta = header.get("meta", {})
    return model, meta if isinstance(meta, dict) else {"meta": meta}
