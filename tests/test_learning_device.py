"""Where the training simulator flies: every tensor on the genomes' device, results back on the CPU.

No CUDA here, so the first test inverts the situation a GPU run meets: the *default* device is set to
"meta" (tensors without data) while the inputs are on the CPU. Any tensor the simulator creates
without naming its inputs' device lands on meta, and the first op mixing it with a CPU tensor, or
reading its data, fails; on a GPU the same slip would mix CPU and CUDA tensors.
"""

from __future__ import annotations

import pytest
import torch

from companion.learning.evaluators import LocalEvaluator, fly_chunk, resolve_device
from companion.learning.sim import Policy, SimConfig, rollout
from companion.perception.dvz import DvzParams
from companion.planning.gnn import GnnArch, init_genomes
from companion.vehicle import batched as dynamics
from companion.vehicle.airframe import load_airframe
from companion.world.batch import WorldConfig, Worlds, sample_worlds

ARCH = GnnArch()
POLICY = Policy(ARCH, DvzParams(), load_airframe())
CFG = SimConfig(episode_s=4.0)


def _inputs() -> tuple[torch.Tensor, Worlds]:
    genomes = init_genomes(ARCH, 6, torch.Generator().manual_seed(3))
    worlds = sample_worlds(2, WorldConfig(n_obstacles=6, moving_fraction=0.3), torch.Generator().manual_seed(4))
    return genomes, worlds


def test_rollout_creates_nothing_off_its_inputs_device() -> None:
    genomes, worlds = _inputs()
    ref = rollout(POLICY, genomes, worlds, CFG)
    dynamics._constants.cache_clear()                    # rebuilt under the meta default below
    torch.set_default_device("meta")
    try:
        got = rollout(POLICY, genomes, worlds, CFG)
    finally:
        torch.set_default_device("cpu")
        dynamics._constants.cache_clear()
    assert got.fitness.device.type == "cpu"
    assert torch.equal(got.fitness, ref.fitness) and torch.equal(got.time_s, ref.time_s)
    assert torch.equal(got.arrived, ref.arrived) and torch.equal(got.collided, ref.collided)


def test_device_specs_resolve_or_fail_by_name() -> None:
    want = "cuda" if torch.cuda.is_available() else "cpu"
    assert resolve_device("auto").type == want
    assert resolve_device("cpu") == torch.device("cpu")
    if not torch.cuda.is_available():
        with pytest.raises(RuntimeError, match=r"device='cuda:0'.*no CUDA"):
            LocalEvaluator("cuda:0")


def test_a_chunk_flown_on_the_cpu_evaluator_equals_the_plain_rollout() -> None:
    genomes, worlds = _inputs()
    ref = rollout(POLICY, genomes, worlds, CFG)
    whole = LocalEvaluator("cpu").evaluate(POLICY, genomes, worlds, CFG, 6, False)
    assert torch.equal(whole.fitness, ref.fitness) and whole.member_steps == ref.member_steps
    # smaller chunks change the batch shapes, so only float rounding may differ (with several threads)
    parts = LocalEvaluator("cpu").evaluate(POLICY, genomes, worlds, CFG, 4, False)
    assert torch.allclose(parts.fitness, ref.fitness, rtol=1e-5) and torch.equal(parts.arrived, ref.arrived)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device (runs where one is present)")
def test_cuda_flies_the_cpu_episodes_to_float_rounding() -> None:
    genomes, worlds = _inputs()
    ref = rollout(POLICY, genomes, worlds, CFG)
    got = fly_chunk(POLICY, genomes, worlds, CFG, False, "cuda")
    assert got.fitness.device.type == "cpu"
    assert torch.equal(got.arrived, ref.arrived) and torch.equal(got.collided, ref.collided)
    assert torch.allclose(got.fitness, ref.fitness, rtol=1e-3)
