"""``LexiSafeConfig.device``: accepted names, a named error for a device this machine lacks,
the CPU path pinned bit for bit, and a run's tensors all on the configured device."""

from __future__ import annotations

import hashlib

import pytest
import torch

from lexi_deep import DeviceUnavailableError, LexiSafeConfig, build_trainer, resolve_device, train
from lexi_deep.device import platform_fingerprint
from lexi_tabular import sample_dataset, uniform_policy
from lexi_tabular.generators import garnet

M = garnet(8, 3, 3, K=2, gamma=0.9, rng=0)
DATA = sample_dataset(M, uniform_policy(M), 400, mode="iid", rng=1)

#: sha256 of the parameters after 6 steps (torch 2.13.0, CPU, one thread; the same digests
#: as before the device option existed), on the platform they were first recorded on: the
#: fallback for any platform :data:`PINNED_BY_PLATFORM` does not list.
PINNED = {
    ("interleaved", "lexisafe"): "1666f7f88c4f6ea7005b37272f891d5c0e973c41b70efe6018c4cea3d73bd8cf",
    ("sequential", "lexisafe"): "e0b71b7f398b3cb326a754c010f992c5088a52ec8d3e86235da2299917bbc4b1",
    ("interleaved", "iql"): "cceac996eb5cefa2fcbedb3de2352cdf73a95724ea35d5083a88d82fab3aa5e5",
}
#: The same runs on other platforms, keyed by (torch's CPU kernel set, CPU model): torch
#: rounds differently with other kernels, so a digest is pinned per platform.
_EPYC_AVX2 = {
    ("interleaved", "lexisafe"): "3be48469f22dd99f673cfc802b9a9c4d2dae7a82adc0f756e1caab5d7a6744fc",
    ("sequential", "lexisafe"): "ab410d961688ca1ad1d041513bd97d9b823b038f10afdcc5f5bb33806ed7ed32",
    ("interleaved", "iql"): "f26894ef416dc1b281e48fbe06005d5e3f6715fc133d36fc33048330e86f938b",
}
PINNED_BY_PLATFORM = {("AVX2", "AMD EPYC"): _EPYC_AVX2}


def _platform() -> tuple[str, str]:
    fp = platform_fingerprint()
    return fp["cpu_capability"], fp["cpu_model"]


def _pinned() -> dict[tuple[str, str], str]:
    return PINNED_BY_PLATFORM.get(_platform(), PINNED)


def _digest(trainer) -> str:
    h = hashlib.sha256()
    for mod in (trainer.policy, getattr(trainer, "critics", None)):
        if mod is None:
            continue
        for k, v in mod.state_dict().items():
            h.update(k.encode())
            h.update(v.detach().cpu().numpy().tobytes())
    return h.hexdigest()


def _config(schedule="interleaved", **kw):
    return LexiSafeConfig(
        gamma=0.9,
        kappa=(3.0, 3.5),
        batch_size=64,
        hidden=16,
        n_agents=2,
        schedule=schedule,
        phase_steps=2,
        **kw,
    )


@pytest.mark.skipif(torch.__version__.split("+")[0] != "2.13.0", reason="pinned on torch 2.13.0")
@pytest.mark.parametrize("schedule, algorithm", list(PINNED))
def test_cpu_run_is_pinned_bit_for_bit(schedule, algorithm):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        t = train(_config(schedule), DATA, 6, algorithm=algorithm, progress=False).trainer
    finally:
        torch.set_num_threads(threads)
    assert _digest(t) == _pinned()[(schedule, algorithm)], _platform()
    # negative control: one more step changes the digest
    t2 = train(_config(schedule), DATA, 7, algorithm=algorithm, progress=False).trainer
    assert _digest(t2) != _pinned()[(schedule, algorithm)]


@pytest.mark.parametrize("name", ["cpu", "cuda", "cuda:1", "mps"])
def test_device_names_are_accepted(name):
    assert LexiSafeConfig(device=name).device == name


@pytest.mark.parametrize("name", ["gpu", "tpu", "", "cuda:x"])
def test_bad_device_names_are_rejected(name):
    with pytest.raises(ValueError, match="device"):
        LexiSafeConfig(device=name)


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_missing_cuda_is_a_named_error():
    with pytest.raises(DeviceUnavailableError, match="CUDA is not available"):
        resolve_device("cuda")
    with pytest.raises(DeviceUnavailableError):
        train(_config(device="cuda:0"), DATA, 1, progress=False)
    with pytest.raises(DeviceUnavailableError):
        build_trainer(_config(device="cuda"), obs_dim=8, action_dim=3, discrete=True, n_costs=2)


def _devices():
    out = ["cpu"]
    if torch.cuda.is_available():
        out.append("cuda")
    return out


@pytest.mark.parametrize("device", _devices())
def test_every_tensor_of_a_run_is_on_the_device(device, tmp_path):
    ck = tmp_path / "ck.pt"
    run = train(_config(device=device), DATA, 3, progress=False, checkpoint_path=ck)
    t, dev = run.trainer, torch.device(device)
    tensors = list(t.policy.parameters()) + list(t.critics.parameters())
    tensors += [t.lam, t.c_tilde, t.kappa, t.xi, run.buffer.obs, run.buffer.act]
    for opt in [t.critic_opt, *t.policy_opts]:
        tensors += [v for s in opt.state.values() for v in s.values() if torch.is_tensor(v)]
    assert all(x.device.type == dev.type for x in tensors)
    resumed = train(
        _config(device=device), DATA, 5, progress=False, checkpoint_path=ck, resume=True
    )
    straight = train(_config(device=device), DATA, 5, progress=False)
    assert _digest(resumed.trainer) == _digest(straight.trainer)
