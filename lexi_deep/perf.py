"""Performance helpers: process-level settings for CPU training (opt-in) and the analytic
matmul FLOP count of a training step (the benchmark's denominator check)."""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

__all__ = ["retain_freed_memory", "lexisafe_step_matmul_flops"]

_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4
_DEFAULT_TRIM, _DEFAULT_MMAP_MAX = 128 * 1024, 65536


def retain_freed_memory(enable: bool = True) -> bool:
    """Keep freed memory in the process instead of returning it to the OS (glibc only).

    glibc serves allocations above its mmap threshold (at most 32 MB) with fresh ``mmap``
    pages and unmaps them on free, so every training step that allocates large activations
    (B batched agents at batch 2048: 67 MB tensors) page-faults on first touch, which makes
    a batched agent slower than one agent alone (``lexi_deep/BENCHMARKS.md``).
    ``enable=True`` sets ``M_MMAP_MAX = 0`` (serve everything from the heap) and
    ``M_TRIM_THRESHOLD`` to 2 GB (never shrink it), so steps reuse the same pages; the cost
    is that the process keeps its peak memory. ``enable=False`` restores glibc's
    defaults. Returns whether the setting was applied (False off glibc/Linux).
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mmap_max, trim = (0, 2**31 - 1) if enable else (_DEFAULT_MMAP_MAX, _DEFAULT_TRIM)
    return bool(mallopt(_M_MMAP_MAX, mmap_max)) and bool(mallopt(_M_TRIM_THRESHOLD, trim))


def _mlp_matmul_flops(dims: list[int]) -> tuple[int, int]:
    """Per sample and member: (forward, backward) matmul FLOPs of an MLP with layer widths
    ``dims``. Forward ``2 d_i d_{i+1}`` per layer; backward the weight gradient (the same
    again) for every layer, plus the input gradient for every layer except two: the first
    (the data needs no gradient, and it is not computed) and a one-unit layer, whose
    rank-one product ``g w^T`` is computed as a broadcast multiplication, not a matmul
    (``lexi_deep.networks``), so it is not counted (``2 d_i`` per sample, under 1% of a
    step)."""
    layers = [2 * a * b for a, b in zip(dims[:-1], dims[1:], strict=True)]
    input_grads = [f for f, d_out in zip(layers[1:], dims[2:], strict=True) if d_out != 1]
    return sum(layers), sum(layers) + sum(input_grads)


def lexisafe_step_matmul_flops(
    config, *, obs_dim: int, action_dim: int, discrete: bool, n_costs: int
) -> int:
    """Matmul FLOPs of one ``LexiSafeTrainer.update`` (interleaved schedule: all K + 1 policy
    phases; sequential: one), counted analytically from the architecture.

    Per step: Q (members ``G x T x (1 + K)``) runs forward twice (target, online) and
    backward once; V (members ``G x (1 + K)``) forward three times (``V(s')``, ``V(s)``,
    ``V(s)`` after the step) and backward once; the policy (members ``G``) forward and
    backward once per phase. Discrete critics output all A action values. The benchmark
    checks this against ``torch.utils.flop_counter.FlopCounterMode``.
    """
    G, M, N = config.n_agents, 1 + n_costs, config.batch_size
    T = 2 if config.twin_critics else 1
    hid = [config.hidden] * config.n_layers
    q_f, q_b = _mlp_matmul_flops(
        [obs_dim if discrete else obs_dim + action_dim, *hid, action_dim if discrete else 1]
    )
    v_f, v_b = _mlp_matmul_flops([obs_dim, *hid, 1])
    p_f, p_b = _mlp_matmul_flops([obs_dim, *hid, action_dim])
    phases = n_costs + 1 if config.schedule == "interleaved" else 1
    per_sample = G * T * M * (2 * q_f + q_b) + G * M * (3 * v_f + v_b) + G * phases * (p_f + p_b)
    return int(N * per_sample)
