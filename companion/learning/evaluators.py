"""Where the population is flown: in this process (default) or spread over a Ray cluster.

The population is cut into chunks of members; each chunk is one simulator call on the same worlds,
so the result does not depend on where (or in which order) the chunks ran.
"""

from __future__ import annotations

from typing import Any, Protocol

import torch

from companion.learning.sim import Policy, Rollout, SimConfig, rollout
from companion.learning.worlds import Worlds


class Evaluator(Protocol):
    def evaluate(self, policy: Policy, genomes: torch.Tensor, worlds: Worlds, cfg: SimConfig, chunk: int,
                 compiled: bool) -> Rollout: ...


def _merge(parts: list[Rollout]) -> Rollout:
    return Rollout(torch.cat([p.fitness for p in parts]), torch.cat([p.arrived for p in parts]),
                   torch.cat([p.collided for p in parts]), torch.cat([p.time_s for p in parts]),
                   sum(p.member_steps for p in parts))


class LocalEvaluator:
    """Chunks one after another in this process."""

    def evaluate(self, policy: Policy, genomes: torch.Tensor, worlds: Worlds, cfg: SimConfig, chunk: int,
                 compiled: bool) -> Rollout:
        return _merge([rollout(policy, genomes[i:i + chunk], worlds, cfg, compiled)
                       for i in range(0, genomes.shape[0], chunk)])


class RayEvaluator:
    """Chunks as Ray tasks on the cluster at `address` (for users who outgrow one machine)."""

    def __init__(self, address: str) -> None:
        try:
            import ray
        except ImportError as exc:
            raise RuntimeError(f"--ray-address {address!r} needs Ray, which is not installed: "
                               f"pip install 'companion[ray]' (or run without --ray-address)") from exc
        self._ray: Any = ray
        if not ray.is_initialized():
            ray.init(address=address)
        self._task = ray.remote(rollout)

    def evaluate(self, policy: Policy, genomes: torch.Tensor, worlds: Worlds, cfg: SimConfig, chunk: int,
                 compiled: bool) -> Rollout:
        refs = [self._task.remote(policy, genomes[i:i + chunk], worlds, cfg, compiled)
                for i in range(0, genomes.shape[0], chunk)]
        return _merge(list(self._ray.get(refs)))


def _worker_init() -> None:
    torch.set_num_threads(1)


class PoolEvaluator:
    """Chunks in parallel worker processes on this machine, one torch thread each."""

    def __init__(self, workers: int) -> None:
        import concurrent.futures
        import multiprocessing

        self._pool = concurrent.futures.ProcessPoolExecutor(
            max_workers=workers, mp_context=multiprocessing.get_context("spawn"), initializer=_worker_init)

    def evaluate(self, policy: Policy, genomes: torch.Tensor, worlds: Worlds, cfg: SimConfig, chunk: int,
                 compiled: bool) -> Rollout:
        futures = [self._pool.submit(rollout, policy, genomes[i:i + chunk], worlds, cfg, compiled)
                   for i in range(0, genomes.shape[0], chunk)]
        return _merge([f.result() for f in futures])

    def close(self) -> None:
        self._pool.shutdown()


def make_evaluator(ray_address: str, workers: int = 0) -> Evaluator:
    if ray_address:
        return RayEvaluator(ray_address)
    return PoolEvaluator(workers) if workers > 1 else LocalEvaluator()
