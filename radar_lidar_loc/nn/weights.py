"""Safe weight I/O: the only place that calls `torch.load`, always with `weights_only=True`.

A weights file is a dict `{"state_dict": {...tensors}, "meta": {...plain values}}` written by
`save_weights`; `meta` records the architecture and how the file was made (command, seeds, commit).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

from radar_lidar_loc.errors import BadWeightsError

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


def set_threads(n: int | None = None) -> None:
    """Limit torch's CPU threads (default: env RLL_TORCH_THREADS or 1; the target has 2 cores)."""
    import torch

    n = n or int(os.environ.get("RLL_TORCH_THREADS", "1"))
    torch.set_num_threads(n)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass  # already set in this process


def save_weights(state_dict: dict, path: str | Path, meta: dict[str, Any]) -> None:
    """Write weights atomically (temporary name, then rename)."""
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"state_dict": {k: v.detach().cpu() for k, v in state_dict.items()}, "meta": meta}, tmp)
    os.replace(tmp, path)


def load_weights(path: str | Path) -> tuple[dict, dict]:
    """Read `(state_dict, meta)`; raise `BadWeightsError` naming the file on any problem."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise BadWeightsError(f"weights file {path} does not exist: train with `rll train ...` or reinstall the package")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for corrupt files
        raise BadWeightsError(f"weights file {path} is corrupt or not a weights file ({type(exc).__name__}: {exc})") from exc
    if not isinstance(blob, dict) or "state_dict" not in blob or "meta" not in blob:
        raise BadWeightsError(f"weights file {path} lacks 'state_dict'/'meta': not written by radar_lidar_loc")
    return blob["state_dict"], blob["meta"]


def load_into(model, path: str | Path) -> dict:
    """Load a weights file into `model` (strict); return its meta. Shape mismatches are BadWeightsError."""
    state, meta = load_weights(path)
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise BadWeightsError(f"weights file {path} does not fit the network: {exc}") from exc
    return meta


def weights_hash(path: str | Path) -> str:
    """Short content hash of a weights file (keys cached descriptors in map stores)."""
    h = hashlib.sha256(Path(path).read_bytes())
    return h.hexdigest()[:16]
