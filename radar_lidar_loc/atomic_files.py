"""Atomic file output: JSON, text, figures, any writer's file, whole directories.

Every writer here writes a temporary sibling of its target (same directory, so the rename stays on
one file system) and renames it over the target with `os.replace`: a reader, or a run stopped half
way, sees the old file or the new one, never half of one (docs/contracts.md, Conventions: no
half-written output that looks complete). On an error the temporary file is removed and the target
is left as it was.
This is the package's only copy of that pattern; use it for every output file.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path to write `path` through; renamed to `path` when the block ends cleanly.

    The temporary name keeps the target's suffix (`x.tmp<pid>.npz`), as writers that pick the
    format by suffix (`np.savez`, `Figure.savefig`) need; the pid keeps two processes writing the
    same target apart. Creates the parent directory.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.stem}.tmp{os.getpid()}{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text(path: str | Path, text: str) -> None:
    """Write `text` (UTF-8) to `path` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def json_safe(value: Any) -> Any:
    """`value` with every non-finite float as None and numpy scalars as Python numbers (strict JSON
    has no NaN or Infinity); dicts, lists and tuples are converted item by item (tuples to lists)."""
    import numpy as np

    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def write_json(path: str | Path, data: Any, *, indent: int = 2, nan_as_null: bool = False) -> None:
    """Write `data` as JSON (`indent` spaces, a final newline) to `path` atomically.

    nan_as_null: strict JSON (`json_safe`: NaN and infinities become null). Without it NaN is
    written as `NaN`, as Python's json module reads it back (the evaluation JSONs of
    docs/contracts.md §3 mark a figure that could not be measured so).
    """
    if nan_as_null:
        data = json_safe(data)
    write_text(path, json.dumps(data, indent=indent, allow_nan=not nan_as_null) + "\n")


def save_figure(fig: Any, path: str | Path, dpi: int = 100) -> None:
    """Save a matplotlib figure to `path` atomically (format from the suffix) and close it."""
    import matplotlib.pyplot as plt

    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi)
    finally:
        plt.close(fig)


def replace_directory(built: str | Path, target: str | Path) -> None:
    """Move the finished directory `built` to `target`, replacing what `target` held.

    An existing `target` is renamed aside first and deleted only once `built` is in place; if the
    move fails it is put back. `built` must lie on `target`'s file system (a sibling, or inside a
    sibling temporary directory).
    """
    built, target = Path(built), Path(target)
    if not target.exists():
        os.replace(built, target)
        return
    old = target.with_name(f".{target.name}.old-{os.getpid()}")
    if old.exists():
        shutil.rmtree(old)
    os.replace(target, old)
    try:
        os.replace(built, target)
    except BaseException:
        os.replace(old, target)
        raise
    shutil.rmtree(old)
