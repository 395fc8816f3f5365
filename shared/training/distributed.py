"""Data-parallel training (`lasp train` under torchrun): ranks, collectives and RNG state.

torchrun starts one process per device and sets RANK, WORLD_SIZE, LOCAL_RANK and the
rendezvous; `DistContext.from_environment` joins the process group (nccl on CUDA
GPUs, gloo on the CPU) and names this process's device. A single process (no
WORLD_SIZE, or 1) is a context of one rank and calls no collective at all, so `lasp
train` without torchrun is exactly the one-process run it always was.

How a batch is split: every rank draws the whole batch of the step from
`step_rng(seed, step)` (the clips, or the streaming cursors of every item: no image
is read for that) and keeps items `shard(batch)`; the data a run sees is then the
same on 1 or N processes, and a checkpoint's sampler state is that of the whole
batch. Each rank reads, decodes and trains on its own items only.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from datetime import timedelta
from typing import Any

import numpy as np
import torch
import torch.distributed as dist


@dataclass(frozen=True)
class DistContext:
    """This process's place in a data-parallel run (rank 0 of 1 without torchrun)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: str | None = None  # None: no process group (one process)

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """Rank 0 logs, prints and writes the checkpoints."""
        return self.rank == 0

    @classmethod
    def from_environment(cls, device: torch.device,
                         env: dict[str, str] | None = None) -> DistContext:
        """The context torchrun's variables describe; joins the process group when there
        are several processes (nccl for a CUDA device, gloo otherwise)."""
        env = dict(os.environ) if env is None else env
        world = int(env.get("WORLD_SIZE", "1"))
        if world <= 1:
            return cls()
        rank, local = int(env["RANK"]), int(env.get("LOCAL_RANK", env["RANK"]))
        backend = "nccl" if device.type == "cuda" else "gloo"
        if not dist.is_initialized():
            # the timeout bounds how long a rank waits on a peer that died mid-step
            dist.init_process_group(backend, rank=rank, world_size=world,
                                    timeout=timedelta(minutes=30))
        return cls(rank=rank, world_size=world, local_rank=local, backend=backend)

    def shard(self, batch: int) -> slice:
        """This rank's items of a global batch of `batch` (contiguous, equal shares)."""
        if batch % self.world_size:
            raise ValueError(f"batch_size {batch} does not split into {self.world_size} "
                             "equal shares: the global batch must be a multiple of the "
                             "number of processes")
        per = batch // self.world_size
        return slice(self.rank * per, (self.rank + 1) * per)

    def all_reduce_sum(self, x: torch.Tensor) -> torch.Tensor:
        """The sum over ranks (autograd-free; `x` itself on one process)."""
        if not self.distributed:
            return x
        y = x.detach().clone()
        dist.all_reduce(y, op=dist.ReduceOp.SUM)
        return y

    def normalizer(self, count: torch.Tensor) -> torch.Tensor:
        """A loss normaliser: the whole batch's count (at least 1) over the ranks divided
        by their number, so DDP's mean of the ranks' gradients is the whole batch's."""
        return self.all_reduce_sum(count).clamp(min=1) / self.world_size

    def mean_metrics(self, values: dict[str, float]) -> dict[str, float]:
        """Each metric averaged over the ranks in one collective (the same on every rank)."""
        if not self.distributed or not values:
            return dict(values)
        keys = sorted(values)
        t = torch.tensor([float(values[k]) for k in keys], dtype=torch.float64)
        t = self.all_reduce_sum(_on_backend(t, self)).cpu() / self.world_size
        return dict(zip(keys, t.tolist(), strict=True))

    def any(self, flag: bool) -> bool:
        """True on every rank when it is True on one (a stop or skip every rank must agree on)."""
        if not self.distributed:
            return flag
        t = _on_backend(torch.tensor([1.0 if flag else 0.0]), self)
        return bool(self.all_reduce_sum(t).item() > 0)

    def gather(self, obj: Any) -> list[Any]:
        """`obj` of every rank, in rank order, on every rank (pickled; small objects)."""
        if not self.distributed:
            return [obj]
        out: list[Any] = [None] * self.world_size
        dist.all_gather_object(out, obj)
        return out

    def barrier(self) -> None:
        if self.distributed:
            dist.barrier()

    def close(self) -> None:
        """Leave the process group this context joined."""
        if self.distributed and dist.is_initialized():
            dist.destroy_process_group()


def _on_backend(t: torch.Tensor, ctx: DistContext) -> torch.Tensor:
    """nccl reduces CUDA tensors only; gloo CPU ones."""
    if ctx.backend == "nccl":
        return t.to(torch.device("cuda", torch.cuda.current_device()))
    return t


def rank_seed(seed: int, rank: int) -> int:
    """The torch seed of a rank after the (identical) model build: its dropout and any
    other draw of torch's own generator differ from the other ranks'."""
    return int(np.random.SeedSequence([int(seed), 7919, int(rank)]).generate_state(1)[0])


def item_seeds(seed: int, step: int, frames: int, items: range) -> list[list[int]]:
    """Seeds [t][b] of the denoising noise of frame t of global batch item b at `step`: a
    function of (seed, step, t, item) only, however the batch is split over processes."""
    return [[int(np.random.SeedSequence([int(seed), int(step), t, b]).generate_state(1)[0])
             for b in items] for t in range(frames)]


def rng_state(device: torch.device) -> dict[str, Any]:
    """This process's torch RNG: the CPU generator and, on a CUDA device, its generator."""
    state: dict[str, Any] = {"cpu": torch.get_rng_state()}
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def set_rng_state(state: dict[str, Any], device: torch.device) -> None:
    torch.set_rng_state(state["cpu"])
    if device.type == "cuda":
        if state.get("cuda") is None:
            print("resume: the checkpoint holds no CUDA RNG state (written on a CPU); the "
                  "GPU's generator starts fresh", file=sys.stderr)
        else:
            torch.cuda.set_rng_state(state["cuda"], device)
