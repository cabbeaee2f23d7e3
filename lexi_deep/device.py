"""Which device a run uses: ``LexiSafeConfig.device`` resolved, with a named error where
the device does not exist on this machine.

Every tensor of a run (parameters, optimiser state, multipliers, the replay buffer) lives on
that device. Two things stay on the CPU by design: parameter initialisation (drawn from a
CPU ``torch.Generator`` seeded by ``config.seed``, then moved, so a seed gives the same
initial networks on every device) and the minibatch generator (the indices are drawn on the
CPU and moved, so a seed gives the same minibatches on every device, and a checkpoint's
generator state is a CPU tensor on every device). A resumed run reproduces an uninterrupted
one bit for bit on the device it ran on; across devices the floating-point kernels differ.
"""

from __future__ import annotations

import platform
from pathlib import Path

import numpy as np
import torch

__all__ = ["DeviceUnavailableError", "DEVICE_TYPES", "resolve_device", "platform_fingerprint"]

#: Device types ``LexiSafeConfig.device`` accepts.
DEVICE_TYPES = ("cpu", "cuda", "mps")


class DeviceUnavailableError(RuntimeError):
    """The configured device is not available on this machine (says which, and why)."""


def parse_device(name: str) -> torch.device:
    """``torch.device(name)`` for a name of ``DEVICE_TYPES`` (``"cpu"``, ``"cuda"``,
    ``"cuda:1"``, ``"mps"``); ``ValueError`` for anything else. Does not check availability."""
    try:
        dev = torch.device(name)
    except (RuntimeError, TypeError) as exc:
        raise ValueError(f"device = {name!r}: not a device name ({exc})") from None
    if dev.type not in DEVICE_TYPES:
        raise ValueError(f"device = {name!r}: expected one of {DEVICE_TYPES} (e.g. 'cuda:1')")
    return dev


def resolve_device(name: str) -> torch.device:
    """The device ``name`` names, checked to exist here.

    Raises:
        DeviceUnavailableError: CUDA or MPS is not available, or the CUDA index is out of
            range (the message names the device and what this machine has).
    """
    dev = parse_device(name)
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise DeviceUnavailableError(
                f"device = {name!r}: CUDA is not available on this machine (torch "
                f"{torch.__version__}, CUDA build: {torch.version.cuda}); use device='cpu'"
            )
        n = torch.cuda.device_count()
        if dev.index is not None and dev.index >= n:
            raise DeviceUnavailableError(f"device = {name!r}: this machine has {n} CUDA device(s)")
    if dev.type == "mps" and not (
        getattr(torch.backends, "mps", None) is not None and torch.backends.mps.is_available()
    ):
        raise DeviceUnavailableError(f"device = {name!r}: MPS is not available on this machine")
    return dev


def platform_fingerprint() -> dict[str, str]:
    """What a torch-trained result depends on beyond its seed: the torch and numpy versions,
    the CPU kernel set torch dispatches to, the machine and the CPU model. Trained networks
    are reproducible bit for bit on one platform, not across platforms (different kernels
    round differently and training amplifies it), so evidence that comes from training
    records this and is compared bit for bit only where it matches
    (``proofs_check/test_results.py``)."""

    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        model = platform.processor()
    return dict(
        torch=str(torch.__version__),
        numpy=str(np.__version__),
        cpu_capability=str(torch.backends.cpu.get_cpu_capability()),
        machine=platform.machine(),
        cpu_model=model,
    )
