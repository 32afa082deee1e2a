"""Where a training run executes: the device, mixed precision, data-parallel ranks, checkpoints, and
sample rendering in DataLoader workers. Both trainers (`place_recognition.py`, `tracking.py`) use it.

- **Device** (`--device`): `auto` (CUDA when torch sees a GPU, else the CPU), `cpu`, `cuda` or
  `cuda:N` (`resolve_device`); CUDA asked for where there is none is a `BadInputError` saying what
  to do.
- **Mixed precision on CUDA only**: the network's forward runs under `torch.autocast` (float16),
  the loss in float32 outside it, the backward through a `GradScaler`. On the CPU everything is
  float32 and the scaler is off, so CPU results do not change.
- **Data parallel** with PyTorch's own launcher: `torchrun --nproc-per-node N -m radar_lidar_loc.cli
  train ...` (several machines: torchrun's rendezvous, README "Training at scale"). `start()` reads
  torchrun's RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR and MASTER_PORT (init_method `env://`) and
  joins the process group: gloo on the CPU, nccl on CUDA, each process on `cuda:LOCAL_RANK`.
  `Runtime.prepare` wraps the model in DistributedDataParallel (gradients averaged over the ranks)
  and synchronizes its batch norms over the ranks (`SyncedBatchNorm2d`: the statistics of the global
  batch, as one process with the combined batch computes them; torch's SyncBatchNorm runs on GPUs
  only). Each rank renders its own shard of samples from its own seed; only rank 0 validates and
  writes files. Per-rank batch sizes: the global batch is ranks x the configured batch.
- **Checkpoints** (`save_checkpoint` / `read_checkpoint`): plain dicts of tensors and Python values
  written with `torch.save` through `atomic_files.atomic_path`, read with `weights_only=True`
  (`nn.weights.load_plain`). Rank 0 reads the file and broadcasts its bytes, so only its machine
  needs it. A run's data order is seeded per (seed, rank, epoch), so a resumed run draws what the
  uninterrupted one would have.
- **Rendering** (`render_in_workers`): a list of jobs (a world's places, a cluster of pairs) run
  by a torch DataLoader's worker processes (niced; 0 workers = in this process), results in order.
"""

from __future__ import annotations

import dataclasses
import os
import re
import socket
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader, Dataset

from radar_lidar_loc.atomic_files import atomic_path
from radar_lidar_loc.errors import BadInputError

CHECKPOINT_FORMAT = "radar_lidar_loc training checkpoint"
CHECKPOINT_VERSION = 1
PROCESS_GROUP_TIMEOUT = timedelta(hours=2)  # ranks wait for each other this long (shards render at different speeds)
_TEXT_BYTES = 256


def resolve_device(spec: str, local_rank: int = 0, world_size: int = 1) -> torch.device:
    """The torch device `--device spec` names; `BadInputError` saying what to do when it cannot be had.

    Under torchrun (`world_size` > 1) `cuda` means `cuda:LOCAL_RANK`; a `cuda:N` naming one GPU
    for several processes is refused.
    """
    text = str(spec).strip().lower()
    if text == "auto":
        text = "cuda" if torch.cuda.is_available() else "cpu"
    if text == "cpu":
        return torch.device("cpu")
    m = re.fullmatch(r"cuda(?::(\d+))?", text)
    if m is None:
        raise BadInputError(f"--device {spec!r} is not a device: pass auto, cpu, cuda or cuda:N")
    if not torch.cuda.is_available():
        why = ("this torch is a CPU-only build" if torch.version.cuda is None
               else "torch sees no NVIDIA GPU (driver, CUDA_VISIBLE_DEVICES)")
        raise BadInputError(f"--device {spec}: CUDA is not available ({why}): pass --device cpu (or auto, which "
                            "takes CUDA where there is one), or run on a machine with an NVIDIA GPU and a CUDA build of torch")
    count = torch.cuda.device_count()
    if m.group(1) is not None:
        if world_size > 1:
            raise BadInputError(f"--device {spec} names one GPU, but torchrun started {world_size} processes: pass "
                                "--device cuda (each process takes cuda:LOCAL_RANK)")
        index = int(m.group(1))
        if index >= count:
            raise BadInputError(f"--device {spec}: this machine has {count} GPU(s), cuda:0 to cuda:{count - 1}")
    else:
        index = local_rank
        if index >= count:
            raise BadInputError(f"local rank {local_rank} takes cuda:{local_rank}, but this machine has {count} GPU(s): "
                                f"start at most {count} processes per machine (torchrun --nproc-per-node {count})")
    return torch.device("cuda", index)


class _AllSum(torch.autograd.Function):
    """Differentiable all-reduce (sum) over a process group: the backward sums the gradients too."""

    @staticmethod
    def forward(ctx: Any, tensor: torch.Tensor, group: Any) -> torch.Tensor:
        ctx.group = group
        out = tensor.clone(memory_format=torch.contiguous_format)
        dist.all_reduce(out, group=group)
        return out

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor, None]:
        out = grad.clone(memory_format=torch.contiguous_format)
        dist.all_reduce(out, group=ctx.group)
        return out, None


class SyncedBatchNorm2d(nn.BatchNorm2d):
    """BatchNorm2d whose training statistics are those of the batch of every rank together.

    Mean and (biased) variance over all ranks' batches, two passes, in float32; the running
    statistics get the same update on every rank. State-dict keys are BatchNorm2d's, so weights
    load into the plain network. In eval mode, or outside a process group, it is BatchNorm2d.
    """

    group: Any = None

    @classmethod
    def replacing(cls, bn: nn.BatchNorm2d, group: Any) -> SyncedBatchNorm2d:
        """A synced twin of `bn` sharing its parameters and buffers."""
        new = cls(bn.num_features, bn.eps, bn.momentum, bn.affine, bn.track_running_stats)
        new.weight, new.bias = bn.weight, bn.bias
        new.running_mean, new.running_var, new.num_batches_tracked = bn.running_mean, bn.running_var, bn.num_batches_tracked
        new.group = group
        new.train(bn.training)
        return new

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or not dist.is_initialized() or dist.get_world_size(self.group) == 1:
            return super().forward(x)
        c = x.shape[1]
        xf = x.float()
        dims = (0, 2, 3)
        count = torch.full((1,), xf.numel() / c, dtype=torch.float32, device=x.device)
        sums = _AllSum.apply(torch.cat([xf.sum(dims), count]), self.group)
        n = sums[c]
        mean = sums[:c] / n
        centred = xf - mean[None, :, None, None]
        var = _AllSum.apply((centred * centred).sum(dims), self.group) / n
        if self.track_running_stats and self.running_mean is not None and self.running_var is not None:
            with torch.no_grad():
                assert self.num_batches_tracked is not None
                self.num_batches_tracked.add_(1)
                f = self.momentum if self.momentum is not None else 1.0 / float(self.num_batches_tracked)
                self.running_mean.mul_(1.0 - f).add_(mean.detach(), alpha=f)
                self.running_var.mul_(1.0 - f).add_(var.detach() * (n / (n - 1.0)).clamp_min(0.0), alpha=f)
        y = centred * torch.rsqrt(var + self.eps)[None, :, None, None]
        if self.affine:
            y = y * self.weight[None, :, None, None] + self.bias[None, :, None, None]
        return y.to(x.dtype)


def sync_batch_norms(module: nn.Module, group: Any) -> nn.Module:
    """Replace every BatchNorm2d under `module` by a `SyncedBatchNorm2d` over `group`, in place."""
    for name, child in module.named_children():
        if isinstance(child, nn.BatchNorm2d) and not isinstance(child, SyncedBatchNorm2d):
            setattr(module, name, SyncedBatchNorm2d.replacing(child, group))
        else:
            sync_batch_norms(child, group)
    return module


def unwrap(model: nn.Module) -> nn.Module:
    """The network inside a DistributedDataParallel wrapper (the model itself otherwise)."""
    inner = model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model
    assert isinstance(inner, nn.Module)
    return inner


@dataclass
class Runtime:
    """One training process: its device, its rank among `world_size` and the process group's backend
    (None = a single process, no process group)."""

    device: torch.device = dataclasses.field(default_factory=lambda: torch.device("cpu"))
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: str | None = None
    bn_group: Any = None

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def mixed_precision(self) -> bool:
        return self.device.type == "cuda"

    @property
    def _comm_device(self) -> torch.device:
        return self.device if self.backend == "nccl" else torch.device("cpu")

    def autocast(self) -> AbstractContextManager:
        """The context the network's forward runs in: float16 autocast on CUDA, nothing on the CPU."""
        return torch.autocast(self.device.type, dtype=torch.float16, enabled=self.mixed_precision)

    def grad_scaler(self) -> torch.amp.GradScaler:
        return torch.amp.GradScaler(self.device.type, enabled=self.mixed_precision)

    def prepare(self, model: nn.Module) -> nn.Module:
        """`model` on the device; with several ranks, its batch norms synced and the model wrapped in
        DistributedDataParallel. Returns what the training step calls (`unwrap` gives the model)."""
        model.to(self.device)
        if self.backend is None:
            return model
        sync_batch_norms(model, self.bn_group)
        # The synced batch norms keep the running statistics equal on every rank: buffers are synced
        # once at the start, not before every forward.
        return nn.parallel.DistributedDataParallel(model, device_ids=[self.device.index] if self.device.type == "cuda"
                                                   else None, forward_sync_buffers=False)

    def backward_and_step(self, loss: torch.Tensor, optimizer: torch.optim.Optimizer, scaler: torch.amp.GradScaler,
                          clip_params: Sequence[torch.Tensor] | None = None, max_norm: float | None = None) -> None:
        """Backward (DDP averages the gradients over the ranks), optional gradient-norm clipping of
        the unscaled gradients, the optimizer step."""
        scaler.scale(loss).backward()
        if clip_params is not None and max_norm is not None:
            scaler.unscale_(optimizer)
            torch.nn.utils.clip_grad_norm_(clip_params, max_norm)
        scaler.step(optimizer)
        scaler.update()

    def mean(self, values: torch.Tensor) -> torch.Tensor:
        """The mean over the ranks of `values` (detached, float64, on the CPU): a step's loss of the global batch."""
        v = values.detach().to(self._comm_device, torch.float64).clone()
        if self.backend is not None:
            dist.all_reduce(v)
            v /= self.world_size
        return v.cpu()

    def min_int(self, n: int) -> int:
        """The smallest of every rank's `n` (steps all ranks can take)."""
        if self.backend is None:
            return int(n)
        t = torch.tensor([int(n)], dtype=torch.int64, device=self._comm_device)
        dist.all_reduce(t, op=dist.ReduceOp.MIN)
        return int(t.item())

    def _all_gather(self, t: torch.Tensor) -> torch.Tensor:
        """(world_size, *t.shape) on the CPU: every rank's `t` (same shape and dtype everywhere)."""
        if self.backend is None:
            return t.detach().cpu()[None].clone()
        src = t.detach().to(self._comm_device).contiguous()
        out = [torch.empty_like(src) for _ in range(self.world_size)]
        dist.all_gather(out, src)
        return torch.stack([o.cpu() for o in out])

    def gather_text(self, text: str) -> list[str]:
        """Every rank's `text` (UTF-8, cut to 256 bytes), in rank order; a collective."""
        raw = text.encode()[:_TEXT_BYTES]
        buf = torch.zeros(_TEXT_BYTES + 2, dtype=torch.uint8)
        buf[0], buf[1] = len(raw) // 256, len(raw) % 256
        buf[2:2 + len(raw)] = torch.tensor(list(raw), dtype=torch.uint8)
        rows = self._all_gather(buf)
        return [bytes(r[2:2 + int(r[0]) * 256 + int(r[1])].tolist()).decode(errors="replace") for r in rows]

    def broadcast_bytes(self, data: bytes | None) -> bytes:
        """Rank 0's `data` on every rank (the others pass None); a collective."""
        if self.backend is None:
            assert data is not None
            return data
        size = torch.tensor([len(data) if data is not None else 0], dtype=torch.int64, device=self._comm_device)
        dist.broadcast(size, 0)
        buf = (torch.frombuffer(bytearray(data), dtype=torch.uint8) if self.is_main and data
               else torch.empty(int(size.item()), dtype=torch.uint8)).to(self._comm_device)
        dist.broadcast(buf, 0)
        return bytes(buf.cpu().numpy().tobytes())

    def device_name(self) -> str:
        if self.device.type == "cuda":
            return f"{self.device} ({torch.cuda.get_device_name(self.device)})"
        return str(self.device)

    def describe(self) -> dict:
        """Where the run trained, for the weights' record: ranks, machines, each rank's device,
        backend, mixed precision; a collective (every rank calls it)."""
        devices = self.gather_text(self.device_name())
        hosts = self.gather_text(socket.gethostname())
        return {"ranks": self.world_size, "nodes": len(set(hosts)), "devices": devices,
                "backend": self.backend, "mixed_precision": self.mixed_precision,
                "launcher": "torchrun" if "TORCHELASTIC_RUN_ID" in os.environ
                else "RANK/WORLD_SIZE environment" if self.world_size > 1 else "single process"}

    def rng_states(self) -> dict:
        """Every rank's torch RNG states (CPU, and CUDA on CUDA), (ranks, n) uint8 tensors; a collective."""
        out = {"torch": self._all_gather(torch.get_rng_state()), "cuda": None}
        if self.device.type == "cuda":
            out["cuda"] = self._all_gather(torch.cuda.get_rng_state(self.device))
        return out

    def set_rng_states(self, states: dict) -> None:
        torch.set_rng_state(states["torch"][self.rank].clone())
        if self.device.type == "cuda" and states.get("cuda") is not None:
            torch.cuda.set_rng_state(states["cuda"][self.rank].clone(), self.device)

    def close(self) -> None:
        """Leave the process group (after the last collective)."""
        if self.backend is not None and dist.is_initialized():
            dist.destroy_process_group()
            self.backend = None


def _env_int(env, name: str, default: int) -> int:
    value = env.get(name)
    if value is None or value == "":
        return default
    try:
        return int(value)
    except ValueError:
        raise BadInputError(f"environment variable {name}={value!r} is not an integer (torchrun sets it)") from None


def start(device: str = "auto", environ=None) -> Runtime:
    """The process's `Runtime`: a single process, or one rank of a torchrun job (WORLD_SIZE > 1),
    which joins the process group through torchrun's environment (`env://`)."""
    env = os.environ if environ is None else environ
    world = _env_int(env, "WORLD_SIZE", 1)
    rank = _env_int(env, "RANK", 0)
    local = _env_int(env, "LOCAL_RANK", 0)
    dev = resolve_device(device, local, world)
    if world <= 1:
        return Runtime(dev)
    missing = [k for k in ("MASTER_ADDR", "MASTER_PORT") if not env.get(k)]
    if missing:
        raise BadInputError(f"WORLD_SIZE is {world} but {', '.join(missing)} is not set: start the ranks with torchrun "
                            "(torchrun --nproc-per-node N -m radar_lidar_loc.cli train ...)")
    if not 0 <= rank < world:
        raise BadInputError(f"RANK {rank} is outside 0..{world - 1}")
    backend = "nccl" if dev.type == "cuda" else "gloo"
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    dist.init_process_group(backend, init_method="env://", rank=rank, world_size=world, timeout=PROCESS_GROUP_TIMEOUT)
    bn_group = dist.new_group(backend=backend, timeout=PROCESS_GROUP_TIMEOUT)
    return Runtime(dev, rank, world, local, backend, bn_group)


# ------------------------------------------------------------------------------------ checkpoints


def save_checkpoint(rt: Runtime, path: Path, state: dict, model: nn.Module, optimizer: torch.optim.Optimizer,
                    scheduler: Any, scaler: torch.amp.GradScaler) -> None:
    """Write a training checkpoint (rank 0; every rank calls this, it gathers their RNG states).

    `state`: the trainer's plain values (trainer, epoch, config, history, ...); the weights, the
    optimizer, scheduler and scaler states and the RNG states are added here.
    """
    rng = rt.rng_states()
    if not rt.is_main:
        return
    blob = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "ranks": rt.world_size, **state,
            "model": {k: v.detach().cpu() for k, v in unwrap(model).state_dict().items()},
            "optimizer": _to_cpu(optimizer.state_dict()), "scheduler": scheduler.state_dict(),
            "scaler": scaler.state_dict(), "rng": rng}
    with atomic_path(path) as tmp:
        torch.save(blob, tmp)


def read_checkpoint(rt: Runtime, path: Path, trainer: str) -> dict:
    """A checkpoint `save_checkpoint` wrote for `trainer`, on every rank (rank 0 reads the file)."""
    from radar_lidar_loc.nn.weights import load_plain

    data = None
    if rt.is_main:
        p = Path(path)
        if not p.is_file():
            raise BadInputError(f"--resume {path}: no such checkpoint (a run writes <--out without .pt>.ckpt after every "
                                "epoch)")
        data = p.read_bytes()
    state = load_plain(rt.broadcast_bytes(data), f"checkpoint {path}")
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise BadInputError(f"{path} is not a radar_lidar_loc training checkpoint: pass the .ckpt file a `rll train ...` "
                            "run wrote")
    if state.get("version") != CHECKPOINT_VERSION:
        raise BadInputError(f"checkpoint {path} has version {state.get('version')}, this code reads {CHECKPOINT_VERSION}: "
                            "resume it with the code that wrote it")
    if state.get("trainer") != trainer:
        raise BadInputError(f"checkpoint {path} is of `rll train {state.get('trainer')}`, not `rll train {trainer}`")
    if state.get("ranks") != rt.world_size:
        raise BadInputError(f"checkpoint {path} was written by a run of {state.get('ranks')} rank(s); this one has "
                            f"{rt.world_size}: resume with as many (each rank's samples and data order depend on it)")
    return state


def restore(rt: Runtime, state: dict, optimizer: torch.optim.Optimizer, scheduler: Any,
            scaler: torch.amp.GradScaler) -> None:
    """Optimizer, scheduler, scaler and this rank's RNG states from a checkpoint (the weights are the
    trainer's to load, before `Runtime.prepare`)."""
    optimizer.load_state_dict(state["optimizer"])
    scheduler.load_state_dict(state["scheduler"])
    if state.get("scaler") and scaler.is_enabled():  # a CPU run's scaler was off: a CUDA resume starts a fresh one
        scaler.load_state_dict(state["scaler"])
    rt.set_rng_states(state["rng"])


def _to_cpu(value: Any) -> Any:
    if isinstance(value, torch.Tensor):
        return value.detach().cpu()
    if isinstance(value, dict):
        return {k: _to_cpu(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_to_cpu(v) for v in value]
    return value


def resumed_config(saved: Any, given: Any, named: set[str], free: Sequence[str] = ("epochs", "workers")) -> Any:
    """The configuration of a resumed run: the checkpoint's (`saved`), with the `free` fields (which
    do not change what is drawn: how long, how many render workers) taken from `given` where the
    command line `named` them. Any other field the command line named must equal the saved one."""
    clash = [f"{n} ({getattr(given, n)!r}, the checkpoint's {getattr(saved, n)!r})" for n in sorted(named)
             if n not in free and getattr(given, n) != getattr(saved, n)]
    if clash:
        raise BadInputError("--resume continues the checkpoint's run, whose settings differ from these options: "
                            + "; ".join(clash) + ". Leave them out (the checkpoint holds them) or start a new run")
    return dataclasses.replace(saved, **{n: getattr(given, n) for n in free if n in named})


# ------------------------------------------------------------------------------------ rendering


class _Jobs(Dataset):
    def __init__(self, jobs: Sequence[Any], run: Callable[[Any], Any]) -> None:
        self.jobs, self.run = list(jobs), run

    def __len__(self) -> int:
        return len(self.jobs)

    def __getitem__(self, i: int) -> Any:
        return self.run(self.jobs[i])


def _as_is(item: Any) -> Any:
    return item


def _niced_worker(_worker_id: int) -> None:
    try:
        os.nice(max(0, 10 - os.nice(0)))  # at least niceness 10, not 10 more than an already niced parent
    except OSError:
        pass


def render_in_workers(jobs: Sequence[Any], run: Callable[[Any], Any], workers: int, progress=None) -> list:
    """`[run(job) for job in jobs]`, computed by `workers` DataLoader worker processes (niced; 0 = in
    this process), in order. `run` must be a module-level function (workers may be spawned) whose
    result depends on its job only (its seed is in the job), so any number of workers gives the same."""
    if not jobs:
        return []
    n = max(0, min(int(workers), len(jobs)))
    # Fork is cheap, but a CUDA context does not survive it: spawn once CUDA is up.
    context = "spawn" if n and torch.cuda.is_initialized() else None
    loader = DataLoader(_Jobs(jobs, run), batch_size=None, shuffle=False, num_workers=n,
                        collate_fn=_as_is, worker_init_fn=_niced_worker if n else None,
                        multiprocessing_context=context,
                        generator=torch.Generator().manual_seed(0))  # leaves the global RNG alone
    out = []
    for item in loader:
        out.append(item)
        if progress is not None:
            progress.update(1)
    return out
