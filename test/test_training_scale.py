"""Training on GPUs and on several processes (radar_lidar_loc.training.runtime), checked on the CPU.

- Two gloo ranks (spawned here, joining through torchrun's environment variables on a free
  localhost port) give the loss, gradients, updated weights and batch-norm statistics of one
  process with the combined batch, within float32 round-off (TOL_*); per-rank batch norm would not
  (checked, so the comparison can fail).
- A resumed run continues the loss curve: 2 epochs straight = 1 epoch + `--resume` 1 epoch (same
  per-step losses and weights within TOL_RESUME), for both trainers, through the `rll` command.
- `--device cuda` without CUDA is one `rll: error:` line saying what to do.
- The weights' record names the ranks and devices.

The fast ones render no simulator worlds: the simulator's renderer (`render_chunk`, `render_world`)
is replaced by seeded synthetic samples of the same shapes (documented per test); the heavy tier
runs the real renderer, under torchrun with two ranks too.
"""

from __future__ import annotations

import math
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from radar_lidar_loc.cli import main
from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.nn.tracking_net import TrackingNet, TrackingNetSpec
from radar_lidar_loc.tracking.matcher import MatcherConfig
from radar_lidar_loc.training import place_recognition as tp
from radar_lidar_loc.training import runtime as rtm
from radar_lidar_loc.training import tracking as tt

# Float32 round-off between one process summing the combined batch and two ranks summing halves
# (batch-norm statistics, loss means, DDP's gradient average). Measured: loss 1e-7 relative,
# gradients 3e-5 of the largest gradient, running statistics 1e-7.
TOL_LOSS = 1e-5        # relative, per loss term
TOL_GRAD = 2e-4        # max |g_ddp - g_one| over all weights / max |g_one|
TOL_RESUME = 1e-6      # relative, per step loss: the same operations in the same order

TINY_MATCHER = {"resolution_m": 2.0, "radar_px": 64, "fft_px": 64, "disc_radius_px": 26, "search_px": 4,
                "rotation_steps": 2, "anchor_px": 96}
TINY_SPEC = {"out_channels": 2, "base_channels": 4, "levels": 2}
# The two-rank comparison's net has one level: max pooling sends a gradient to the larger of two
# near-equal values, and float32 round-off between the two summation orders flips some of those
# choices (gradients then differ by ~1e-3, a real, non-smooth difference unrelated to the ranks).
DDP_SPEC = {**TINY_SPEC, "levels": 1}


def _tiny_cfg(**kw) -> tt.TrackingTrainConfig:
    return tt.TrackingTrainConfig(matcher=MatcherConfig(**TINY_MATCHER), spec=TrackingNetSpec(**TINY_SPEC), **kw)


def _synthetic_pairs(n: int, cfg: tt.TrackingTrainConfig, seed) -> tt.PairSet:
    """Seeded stand-in for rendered pairs: sparse random radar and map images, offsets in range."""
    rng = np.random.default_rng(seed)
    m = cfg.matcher
    w = m.fft_px
    lim = 0.8 * m.search_m
    radar = (rng.random((n, w, w)) < 0.05).astype(np.float16) * rng.random((n, w, w)).astype(np.float16)
    maps = (rng.random((n, w, w)) < 0.08).astype(np.float16)
    delta = np.column_stack([rng.uniform(-lim, lim, n), rng.uniform(-lim, lim, n),
                             rng.uniform(-0.8, 0.8, n) * math.radians(m.search_deg)])
    return tt.PairSet(radar, maps, rng.uniform(-0.3, 0.3, n), rng.uniform(-0.25, 0.25, (n, 2)) * m.resolution_m, delta)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ------------------------------------------------------------------------------------ devices


def test_device_choices_resolve_and_bad_ones_say_what_to_do():
    assert rtm.resolve_device("cpu") == torch.device("cpu")
    assert rtm.resolve_device("auto") == (torch.device("cuda", 0) if torch.cuda.is_available() else torch.device("cpu"))
    with pytest.raises(BadInputError, match="pass auto, cpu, cuda or cuda:N"):
        rtm.resolve_device("tpu")
    if not torch.cuda.is_available():
        for spec in ("cuda", "cuda:1"):
            with pytest.raises(BadInputError, match="CUDA is not available .*pass --device cpu"):
                rtm.resolve_device(spec)


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the message of a machine without CUDA")
@pytest.mark.parametrize("trainer", ["tracking", "place-recognition"])
def test_device_cuda_without_cuda_is_one_clear_error(trainer, tmp_path, capsys):
    out = tmp_path / "w.pt"
    assert main(["train", trainer, "--device", "cuda", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rll: error: --device cuda: CUDA is not available"), err
    assert "pass --device cpu" in err[0]
    assert not out.exists() and not out.with_suffix(".ckpt").exists()


# ------------------------------------------------------------------------------------ two ranks


def _rank_main(rank: int, world: int, port: int, out_dir: str) -> None:
    """One of two gloo ranks, started as torchrun would (its environment variables)."""
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(world),
                      LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    rt = rtm.start("cpu")
    cfg = _tiny_cfg(batch=2)
    torch.manual_seed(3)
    net = TrackingNet(TrackingNetSpec(**DDP_SPEC))
    pairs = _synthetic_pairs(4, cfg, 11)
    mine = np.arange(rank * 2, rank * 2 + 2)  # this rank's half of the combined batch of 4
    model = rt.prepare(net)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    loss = tt.train_step(model, opt, rt.grad_scaler(), pairs.batch(mine), cfg, rt)
    result = {"loss": torch.tensor(loss, dtype=torch.float64),
              "grads": {n: p.grad.detach().clone() for n, p in net.named_parameters()},
              "state": {k: v.detach().clone() for k, v in net.state_dict().items()},
              "min_steps": torch.tensor(rt.min_int(5 + rank))}
    where = rt.describe()
    if rank == 0:
        torch.save(result, Path(out_dir) / "rank0.pt")
        (Path(out_dir) / "where.yaml").write_text(yaml.safe_dump(where))
    else:
        torch.save({"state": result["state"]}, Path(out_dir) / "rank1.pt")
    rt.close()


def _one_process(pairs: tt.PairSet, idx_groups: list[np.ndarray], cfg) -> dict:
    """One process, plain batch norm: the step on each group of samples as a batch of its own, the
    losses and gradients averaged (groups = [all] is the combined batch)."""
    torch.manual_seed(3)
    net = TrackingNet(TrackingNetSpec(**DDP_SPEC))
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    opt.zero_grad()
    losses = []
    for idx in idx_groups:
        loss, l1, l2, _ = tt.batch_loss(net, *pairs.batch(idx), cfg)
        (loss / len(idx_groups)).backward()
        losses.append([loss.item(), l1.item(), l2.item()])
    torch.nn.utils.clip_grad_norm_(net.parameters(), 5.0)
    grads = {n: p.grad.detach().clone() for n, p in net.named_parameters()}
    opt.step()
    return {"loss": np.mean(losses, axis=0), "grads": grads, "state": net.state_dict()}


def _max_rel(a: dict, b: dict, keys=None) -> float:
    """max |a - b| over the tensors `keys` (default: every floating-point one of `b`) / max |b| over them."""
    keys = [k for k in b if b[k].is_floating_point()] if keys is None else keys
    diff = max(float((a[k].double() - b[k].double()).abs().max()) for k in keys)
    return diff / max(float(b[k].double().abs().max()) for k in keys)


def test_two_gloo_ranks_equal_one_process_with_the_combined_batch(tmp_path):
    import torch.multiprocessing as mp

    mp.start_processes(_rank_main, args=(2, _free_port(), str(tmp_path)), nprocs=2, join=True, start_method="spawn")
    ddp = torch.load(tmp_path / "rank0.pt", weights_only=True)
    other = torch.load(tmp_path / "rank1.pt", weights_only=True)
    cfg = _tiny_cfg(batch=2)
    pairs = _synthetic_pairs(4, cfg, 11)
    one = _one_process(pairs, [np.arange(4)], cfg)
    assert np.allclose(ddp["loss"].numpy(), one["loss"], rtol=TOL_LOSS, atol=0), (ddp["loss"], one["loss"])
    assert _max_rel(ddp["grads"], one["grads"]) < TOL_GRAD
    for stat in ("running_mean", "running_var"):  # batch-norm statistics of the global batch, on every rank
        keys = [k for k in one["state"] if k.endswith(stat)]
        assert keys and _max_rel(ddp["state"], one["state"], keys) < TOL_LOSS, stat
    assert all(torch.equal(other["state"][k], v) for k, v in ddp["state"].items())  # both ranks: the same network
    assert int(ddp["min_steps"]) == 5
    # Per-rank batch norm (each half normalized on its own) is measurably another step: the test can fail.
    halves = _one_process(pairs, [np.arange(2), np.arange(2, 4)], cfg)
    assert _max_rel(halves["grads"], one["grads"]) > 100 * TOL_GRAD
    where = yaml.safe_load((tmp_path / "where.yaml").read_text())
    assert where["ranks"] == 2 and where["devices"] == ["cpu", "cpu"] and where["backend"] == "gloo"
    assert where["nodes"] == 1 and where["mixed_precision"] is False


def test_synced_batch_norm_keeps_the_plain_state_dict_keys():
    net = TrackingNet(TrackingNetSpec(**TINY_SPEC))
    keys = list(net.state_dict())
    rtm.sync_batch_norms(net, None)
    assert any(isinstance(m, rtm.SyncedBatchNorm2d) for m in net.modules())
    assert list(net.state_dict()) == keys
    TrackingNet(TrackingNetSpec(**TINY_SPEC)).load_state_dict(net.state_dict())


# ------------------------------------------------------------------------------------ resume


def _fake_render_chunk(job):
    """Stand-in for the simulator (`tracking.render_chunk`): the chunk's count of synthetic pairs,
    seeded by the chunk's own seed key, as the real renderer is."""
    chunk, cfg = job
    return _synthetic_pairs(chunk.count, cfg, list(chunk.seed_key))


def _tracking_cli(out: Path, cfg_file: Path, *extra: str) -> None:
    assert main(["train", "tracking", "--config", str(cfg_file), "--presets", "campus", "--seeds", "1", "--pairs", "8",
                 "--val-pairs", "2", "--device", "cpu", "--workers", "0", "--out", str(out), "--force", *extra]) == 0


def _ckpt(path: Path) -> dict:
    return torch.load(path, weights_only=True)


def test_tracking_resume_continues_the_loss_curve_and_the_record_names_ranks(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(tt, "render_chunk", _fake_render_chunk)
    cfg_file = tmp_path / "tiny.yaml"
    cfg_file.write_text(yaml.safe_dump({"batch": 2, "matcher": TINY_MATCHER, "spec": TINY_SPEC}))
    _tracking_cli(tmp_path / "straight.pt", cfg_file, "--epochs", "2")
    _tracking_cli(tmp_path / "cut.pt", cfg_file, "--epochs", "1")
    first = _ckpt(tmp_path / "cut.ckpt")
    assert first["epoch"] == 1 and len(first["history"]["step_loss"]) == 4
    assert main(["train", "tracking", "--resume", str(tmp_path / "cut.ckpt"), "--epochs", "2", "--device", "cpu",
                 "--workers", "0", "--out", str(tmp_path / "cut.pt"), "--force"]) == 0
    a, b = _ckpt(tmp_path / "straight.ckpt"), _ckpt(tmp_path / "cut.ckpt")
    assert b["epoch"] == 2 and len(b["history"]["step_loss"]) == 8
    np.testing.assert_allclose(b["history"]["step_loss"], a["history"]["step_loss"], rtol=TOL_RESUME)
    assert _max_rel(b["model"], a["model"]) < TOL_RESUME * 10
    record = yaml.safe_load((tmp_path / "cut.yaml").read_text())
    assert record["distributed"]["ranks"] == 1 and record["distributed"]["devices"] == ["cpu"]
    assert record["distributed"]["global_batch"] == 2 and len(record["validation"]) == 3
    _assert_simulator_provenance(record)
    assert [r["first_epoch"] for r in record["runs"]] == [1, 2]
    # A recipe option that differs from the checkpoint's is refused, naming it.
    capsys.readouterr()
    assert main(["train", "tracking", "--resume", str(tmp_path / "cut.ckpt"), "--pairs", "9", "--device", "cpu",
                 "--out", str(tmp_path / "x.pt")]) == 2
    assert "train_pairs (9, the checkpoint's 8)" in capsys.readouterr().err
    assert not (tmp_path / "x.pt").exists()


def _fake_render_world(job) -> str:
    """Stand-in for the simulator (`place_recognition.render_world`): synthetic places of the world's
    ring x sector size, seeded by (preset, seed), on two 'routes', written to the job's cache path."""
    preset, seed, routes, cfg, path = job
    rng = np.random.default_rng([seed, len(preset)])
    n = 6 * routes
    poses = np.zeros((n, 2, 3))
    poses[:, 0, 0] = np.arange(n) * 10.0
    poses[:, 1, 0] = poses[:, 0, 0] + rng.normal(0, 0.5, n)
    radar = rng.random((n, 2, cfg.rings, cfg.sectors)).astype(np.float32)
    lidar = (rng.random((n, 2, cfg.rings, cfg.sectors)) < 0.2).astype(np.float32)
    tp.PlaceSamples(poses, radar, lidar, np.zeros(n, np.int64), np.arange(n) % routes).save(Path(path))
    return str(path)


def _pr_cli(out: Path, cache: Path, *extra: str) -> None:
    assert main(["train", "place-recognition", "--presets", "campus", "--seeds", "1,2", "--routes-per-world", "2",
                 "--batch-places", "4", "--routes-per-batch", "2", "--base-channels", "2", "--device", "cpu",
                 "--workers", "0", "--cache", str(cache), "--out", str(out), "--force", *extra]) == 0


def test_place_recognition_resume_continues_the_loss_curve(tmp_path, monkeypatch):
    monkeypatch.setattr(tp, "render_world", _fake_render_world)
    cache = tmp_path / "cache"
    _pr_cli(tmp_path / "straight.pt", cache, "--epochs", "2")
    _pr_cli(tmp_path / "cut.pt", cache, "--epochs", "1")
    assert main(["train", "place-recognition", "--resume", str(tmp_path / "cut.ckpt"), "--epochs", "2", "--device",
                 "cpu", "--cache", str(cache), "--out", str(tmp_path / "cut.pt"), "--force"]) == 0
    a, b = _ckpt(tmp_path / "straight.ckpt"), _ckpt(tmp_path / "cut.ckpt")
    assert len(a["history"]["step_loss"]) >= 4
    np.testing.assert_allclose(b["history"]["step_loss"], a["history"]["step_loss"], rtol=TOL_RESUME)
    assert _max_rel(b["model"], a["model"]) < TOL_RESUME * 10
    record = yaml.safe_load((tmp_path / "cut.yaml").read_text())
    assert record["distributed"]["ranks"] == 1 and record["distributed"]["devices"] == ["cpu"]
    assert [e["epoch"] for e in record["epochs"]] == [1, 2] and record["config"]["base_channels"] == 2
    _assert_simulator_provenance(record)


def test_a_checkpoint_of_another_trainer_or_rank_count_or_no_checkpoint_is_refused(tmp_path):
    rt = rtm.Runtime()
    net = TrackingNet(TrackingNetSpec(**TINY_SPEC))
    opt = torch.optim.Adam(net.parameters())
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, 0.9)
    path = tmp_path / "t.ckpt"
    rtm.save_checkpoint(rt, path, {"trainer": "tracking", "epoch": 1}, net, opt, sched, rt.grad_scaler())
    assert rtm.read_checkpoint(rt, path, "tracking")["epoch"] == 1
    with pytest.raises(BadInputError, match="not `rll train place-recognition`"):
        rtm.read_checkpoint(rt, path, "place-recognition")
    with pytest.raises(BadInputError, match="1 rank\\(s\\); this one has 2"):
        rtm.read_checkpoint(rtm.Runtime(world_size=2), path, "tracking")  # (rank 0 of 2: no process group needed to read)
    (tmp_path / "junk.ckpt").write_bytes(b"not a checkpoint")
    with pytest.raises(BadInputError, match="corrupt or not"):
        rtm.read_checkpoint(rt, tmp_path / "junk.ckpt", "tracking")
    with pytest.raises(BadInputError, match="no such checkpoint"):
        rtm.read_checkpoint(rt, tmp_path / "none.ckpt", "tracking")


def _square(job):
    return np.full(3, job[0] * job[1], np.int64), os.getpid()


def test_rendering_in_workers_gives_the_same_in_order_whatever_the_worker_count():
    jobs = [(k, k + 1) for k in range(5)]
    results = {n: rtm.render_in_workers(jobs, _square, n) for n in (0, 2)}
    for n, res in results.items():
        assert [int(r[0][0]) for r in res] == [k * (k + 1) for k in range(5)], n
    assert {pid for _, pid in results[0]} == {os.getpid()}
    assert os.getpid() not in {pid for _, pid in results[2]}  # rendered by worker processes


# ------------------------------------------------------------------------------------ heavy: real rendering


@pytest.mark.heavy  # renders simulated worlds (tens of seconds each on the loaded 2-core machine)
def test_torchrun_two_ranks_train_tracking_on_rendered_pairs(tmp_path):
    """`torchrun --nproc-per-node 2 -m radar_lidar_loc.cli train tracking ...` on a free localhost
    port: each rank renders its own pairs; rank 0 alone writes, the record names both ranks."""
    cfg_file = tmp_path / "tiny.yaml"
    cfg_file.write_text(yaml.safe_dump({"batch": 2, "matcher": TINY_MATCHER, "spec": TINY_SPEC}))
    out = tmp_path / "ddp.pt"
    torchrun = shutil.which("torchrun", path=str(Path(sys.executable).parent))
    assert torchrun, "torchrun is installed with torch"
    env = {**os.environ, "RLL_TORCH_THREADS": "1"}
    res = subprocess.run([torchrun, "--nproc-per-node", "2", "--master-addr", "127.0.0.1", "--master-port",
                          str(_free_port()), "-m", "radar_lidar_loc.cli", "train", "tracking", "--config", str(cfg_file),
                          "--presets", "campus", "--seeds", "1", "--pairs", "8", "--val-pairs", "2", "--epochs", "2",
                          "--device", "cpu", "--workers", "1", "--out", str(out)],
                         capture_output=True, text=True, timeout=900, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.count("wrote ") == 1, res.stdout
    record = yaml.safe_load(out.with_suffix(".yaml").read_text())
    d = record["distributed"]
    assert d["ranks"] == 2 and d["devices"] == ["cpu", "cpu"] and d["backend"] == "gloo" and d["launcher"] == "torchrun"
    assert d["global_batch"] == 4 and len(record["validation"]) == 3
    ckpt = _ckpt(out.with_suffix(".ckpt"))
    assert ckpt["ranks"] == 2 and ckpt["rng"]["torch"].shape[0] == 2 and len(ckpt["history"]["step_loss"]) == 4


@pytest.mark.heavy  # renders the same simulated worlds three times
def test_resumed_tracking_run_on_rendered_pairs_continues_the_loss_curve(tmp_path):
    cfg_file = tmp_path / "tiny.yaml"
    cfg_file.write_text(yaml.safe_dump({"batch": 2, "matcher": TINY_MATCHER, "spec": TINY_SPEC, "workers": 1}))
    _tracking_cli(tmp_path / "straight.pt", cfg_file, "--epochs", "2")
    _tracking_cli(tmp_path / "cut.pt", cfg_file, "--epochs", "1")
    assert main(["train", "tracking", "--resume", str(tmp_path / "cut.ckpt"), "--epochs", "2", "--device", "cpu",
                 "--out", str(tmp_path / "cut.pt"), "--force"]) == 0
    a, b = _ckpt(tmp_path / "straight.ckpt"), _ckpt(tmp_path / "cut.ckpt")
    np.testing.assert_allclose(b["history"]["step_loss"], a["history"]["step_loss"], rtol=TOL_RESUME)
    for val_a, val_b in zip(a["history"]["val"], b["history"]["val"], strict=True):  # epochs 0-2
        assert val_b == pytest.approx(val_a, rel=1e-5)


def _assert_simulator_provenance(record: dict) -> None:
    """A weights record names the simulator it was trained on and says the real data is test data."""
    from radar_lidar_loc.sim.drives import DRIVE_MODEL
    from radar_lidar_loc.sim.radar_model import radar_model_fingerprint

    sim = record["simulator"]
    assert sim["radar_model"] == radar_model_fingerprint() and sim["drive_model"] == DRIVE_MODEL
    assert "real Oxford sample" in sim["data_policy"] and "test data" in sim["data_policy"]
