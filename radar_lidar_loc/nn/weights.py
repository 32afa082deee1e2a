"""Safe weight I/O: the only place that calls `torch.load`, always with `weights_only=True` (weights
files here, training checkpoints through `load_plain`).

A weights file is a dict `{"state_dict": {...tensors}, "meta": {...plain values}}` written by
`save_weights`; `meta` records the architecture and how the file was made (command, seeds, commit).
"""

from __future__ import annotations

import hashlib
import os
import re
import warnings
from pathlib import Path
from typing import Any

from radar_lidar_loc.atomic_files import atomic_path
from radar_lidar_loc.errors import BadWeightsError

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


def set_threads(n: int | None = None) -> None:
    """The CPU settings for running the networks and the matcher: threads limited (default: env
    RLL_TORCH_THREADS or 1; the target has 2 cores): OpenCV's (the networks' ONNX twins under its
    DNN module, the matcher's warps and DFTs) and, in a process that imported torch (training),
    torch's. Freed buffers are kept in the heap (`heap.keep_freed_memory`)."""
    import sys

    import cv2

    from radar_lidar_loc.heap import keep_freed_memory

    keep_freed_memory()
    n = n or int(os.environ.get("RLL_TORCH_THREADS", "1"))
    cv2.setNumThreads(n)
    torch = sys.modules.get("torch")  # never imported here: the nodes run without it
    if torch is not None:
        torch.set_num_threads(n)
        try:
            torch.set_num_interop_threads(1)
        except RuntimeError:
            pass  # already set in this process


def save_weights(state_dict: dict, path: str | Path, meta: dict[str, Any]) -> None:
    """Write weights atomically (temporary name, then rename), and their ONNX twin beside them
    (`nn.onnx_export`: what inference runs; `meta` names the network)."""
    import torch

    from radar_lidar_loc.nn.onnx_export import export_weights

    with atomic_path(path) as tmp:
        torch.save({"state_dict": {k: v.detach().cpu() for k, v in state_dict.items()}, "meta": meta}, tmp)
    export_weights(path)


_NOT_WEIGHTS = "retrain with `rll train ...` or reinstall the package"


def load_weights(path: str | Path) -> tuple[dict, dict]:
    """Read `(state_dict, meta)`; raise `BadWeightsError` naming the file on any problem.

    Any file torch's safe loader refuses (a pickle holding code or other objects, garbage, a
    truncated archive) is one line naming the file and what to do; torch's own multi-line advice
    (which suggests loading untrusted files unsafely) is never passed on, nor its warnings.
    """
    import torch

    path = Path(path)
    if not path.is_file():
        raise BadWeightsError(f"weights file {path} does not exist: train with `rll train ...` or reinstall the package")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # e.g. "Detected pickle protocol 4": the error below says it all
            blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for corrupt files
        raise BadWeightsError(f"weights file {path} is corrupt or not a radar_lidar_loc weights file "
                              f"({_load_failure(exc)}): {_NOT_WEIGHTS}") from None
    if not isinstance(blob, dict) or "state_dict" not in blob or "meta" not in blob:
        raise BadWeightsError(f"weights file {path} is not a radar_lidar_loc weights file (it lacks "
                              f"'state_dict'/'meta'): {_NOT_WEIGHTS}")
    return blob["state_dict"], blob["meta"]


def load_plain(data: bytes, what: str) -> Any:
    """Plain tensors and Python values (dicts, lists, numbers, strings) from `torch.save` bytes, read
    with `weights_only=True` (a training checkpoint); `BadInputError` naming `what` when the safe
    loader refuses them."""
    import io

    import torch

    from radar_lidar_loc.errors import BadInputError

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for corrupt files
        raise BadInputError(f"{what} is corrupt or not a radar_lidar_loc training checkpoint ({_load_failure(exc)}): "
                            "pass the .ckpt file a `rll train ...` run wrote") from None


def _load_failure(exc: Exception) -> str:
    """A short plain reason why torch's safe loader refused a file, without torch's advice."""
    text = str(exc)
    if "Weights only load failed" in text or "WeightsUnpickler" in text:
        m = re.search(r"Unsupported global: GLOBAL ([\w.]{1,80})", text)
        if m:
            return f"it would call or build the Python object {m.group(1)}, which no weights file holds; not loaded"
        return "not data the safe loader accepts: garbage, or a pickle of other objects"
    lines = text.strip().splitlines()
    first = " ".join(lines[0].split()).split(". ")[0] if lines else ""
    if not first or "weights_only" in first:
        return type(exc).__name__
    return f"{type(exc).__name__}: {first[:160]}"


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
