"""The accelerator benchmark's smoke mode runs on the CPU (its figures are not asserted;
only that every configuration runs and reports)."""

import importlib.util
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]


def test_gpu_benchmark_smoke_mode_runs_on_cpu(tmp_path):
    spec = importlib.util.spec_from_file_location("gpu_bench", ROOT / "benchmarks" / "gpu.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    threads = torch.get_num_threads()
    try:
        res = mod.main(["--smoke", "--device", "cpu", "--out", str(tmp_path / "gpu.json")])
    finally:
        torch.set_num_threads(threads)
    algos = {(r["algo"], r["K"], r["B"]) for r in res["rows"]}
    assert ("lexisafe", 3, 2) in algos and ("plain IQL (CORL-style)", 0, 1) in algos
    assert all(r["ms_per_step"] > 0 for r in res["rows"])
    assert (tmp_path / "gpu.json").exists()
