"""Numeric precision of the model's compute: fp32, or bf16 autocast on CPUs with bf16 units;
training also offers fp16 autocast (`TRAIN_PRECISIONS`) for GPUs without bf16 units,
whose loss the training loop scales (torch.amp.GradScaler) so fp16 gradients do not
underflow.

bf16 runs the convolutions, attention and matmuls in bfloat16 (oneDNN takes its
AMX / AVX-512-bf16 kernels on CPUs that have them; channels-last images keep the
convolutions in the layout those kernels want) while weights, the optimiser and
the loss stay fp32: `outputs_to_float` hands the loss fp32 tensors, since
scatter-based targets and the focal loss need one dtype and fp32 accuracy.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import fields, replace
from typing import TypeVar

import torch

from ..settings import PRECISIONS  # declared once, beside the option that offers them

T = TypeVar("T")
# what a training run may compute in: the inference precisions and fp16 (with loss scaling)
TRAIN_PRECISIONS = (*PRECISIONS, "fp16")


def check_precision(precision: str, allowed: tuple[str, ...] = PRECISIONS) -> str:
    """`precision` if it is one of `allowed`: the inference precisions unless a caller that
    trains passes TRAIN_PRECISIONS (fp16 needs the training loop's loss scaling)."""
    if precision not in allowed:
        raise ValueError(f"precision must be one of {allowed}, not {precision!r}")
    return precision


@contextlib.contextmanager
def compute_precision(precision: str, device: torch.device | str = "cpu") -> Iterator[None]:
    """The forward pass's autocast for `precision` (no-op for fp32)."""
    if check_precision(precision, TRAIN_PRECISIONS) == "fp32":
        yield
        return
    dtype = torch.float16 if precision == "fp16" else torch.bfloat16
    with torch.autocast(device_type=torch.device(device).type, dtype=dtype):
        yield


def outputs_to_float(out: T) -> T:
    """A (frozen dataclass) model output with every reduced-precision float tensor in fp32."""
    changes = {}
    for f in fields(out):  # type: ignore[arg-type]
        v = getattr(out, f.name)
        if isinstance(v, torch.Tensor) and v.dtype in (torch.bfloat16, torch.float16):
            changes[f.name] = v.float()
        elif v is not None and hasattr(v, "__dataclass_fields__") and not isinstance(v, type):
            changes[f.name] = outputs_to_float(v)
    return replace(out, **changes) if changes else out  # type: ignore[type-var]
