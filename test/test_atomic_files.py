"""`radar_lidar_loc.atomic_files`: every output is all there or not there; JSON with and without NaN."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from radar_lidar_loc.atomic_files import (
    atomic_path,
    json_safe,
    replace_directory,
    save_figure,
    write_json,
    write_text,
)


def test_write_json_keeps_nan_or_writes_strict_json(tmp_path):
    data = {"a": float("nan"), "b": [1.5, np.float32(2.0), np.int64(3)], "c": (float("inf"),)}
    write_json(tmp_path / "sub" / "loose.json", {"a": float("nan"), "b": 1})
    text = (tmp_path / "sub" / "loose.json").read_text()
    assert text.endswith("}\n") and "NaN" in text and math.isnan(json.loads(text)["a"])
    write_json(tmp_path / "strict.json", data, indent=1, nan_as_null=True)
    assert json.loads((tmp_path / "strict.json").read_text()) == {"a": None, "b": [1.5, 2.0, 3], "c": [None]}
    assert json_safe({"x": [np.float64("nan")]}) == {"x": [None]}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["strict.json", "sub"]  # no temporary file left


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "out.json"
    write_text(target, "old")
    with pytest.raises(TypeError):
        write_json(target, {"not json": object()})
    assert target.read_text() == "old"
    with pytest.raises(RuntimeError), atomic_path(tmp_path / "cache.npz") as tmp:
        assert tmp.suffix == ".npz" and tmp.parent == tmp_path
        np.savez(tmp, x=np.zeros(3))
        raise RuntimeError("interrupted")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]


def test_save_figure_writes_the_png_and_closes_the_figure(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    save_figure(fig, tmp_path / "f.png", dpi=50)
    assert (tmp_path / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not plt.fignum_exists(fig.number)


def test_replace_directory_swaps_a_finished_folder_in(tmp_path):
    target, built = tmp_path / "map", tmp_path / ".map.building"
    built.mkdir()
    (built / "new").write_text("1")
    replace_directory(built, target)
    assert [p.name for p in target.iterdir()] == ["new"] and not built.exists()
    built.mkdir()
    (built / "newer").write_text("2")
    replace_directory(built, target)
    assert [p.name for p in target.iterdir()] == ["newer"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map"]  # the old folder is gone
