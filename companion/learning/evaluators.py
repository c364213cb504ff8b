"""Where the population is flown: in this process (default) or spread over a Ray cluster.

The population is cut into chunks of members; each chunk is one simulator call on the same worlds,
so the result does not depend on where (or in which order) the chunks ran. Each chunk is flown on the
evaluator's device ("auto": CUDA where the process that flies it has it, else the CPU; resolved where
the chunk runs, so Ray workers pick their own) and its results come back on the CPU.
"""

from __future__ import annotations

from typing import Any, Protocol

import torch

from companion.learning.sim import Rollout, SimConfig, rollout
from companion.planning.gnn import Policy
from companion.world.batch import Worlds


class Evaluator(Protocol):
    def evaluate(self, policy: Policy, genomes: torch.Tensor, worlds: Worlds, cfg: SimConfig, chunk: int,
                 compiled: bool) -> Rollout: ...


def resolve_device(spec: str) -> torch.device:
    """"auto" -> CUDA when present, else the CPU; anything else as torch names it ("cpu", "cuda:1")."""
    if spec == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(spec)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise RuntimeError(f"device={spec!r}: this torch build or machine has no CUDA device; use \"auto\" or \"cpu\"")
    return dev


def fly_chunk(policy: Policy, genomes: torch.Tensor, worlds: Worlds, cfg: SimConfig, compiled: bool,
              device: str = "cpu") -> Rollout:
    """One simulator call on `device`; the results on the CPU."""
    dev = resolve_device(device)
    r = rollout(policy, genomes.to(dev), worlds, cfg, compiled)      # rollout moves the worlds to the genomes
    return Rollout(r.fitness.cpu(), r.arrived.cpu(), r.collided.cpu(), r.time_s.cpu(), r.member_steps)


def _merge(parts: list[Rollout]) -> Rollout:
    return Rollout(torch.cat([p.fitness for p in parts]), torch.cat([p.arrived for p in parts]),
                   torch.cat([p.collided for p in parts]), torch.cat([p.time_s for p in parts]),
                   sum(p.member_steps for p in parts))


class LocalEvaluator:
    """Chunks one after another in this process."""

    def __init__(self, device: str = "cpu") -> None:
        self.device = device
        resolve_device(device)        # a bad device fails here, before any flying

    def evaluate(self, policy: Policy, genomes: torch.Tensor, worlds: Worlds, cfg: SimConfig, chunk: int,
                 compiled: bool) -> Rollout:
        return _merge([fly_chunk(policy, genomes[i:i + chunk], worlds, cfg, compiled, self.device)
                       for i in range(0, genomes.shape[0], chunk)])


class RayEvaluator:
    """Chunks as Ray tasks on the cluster at `address` (for users who outgrow one machine)."""

    def __init__(self, address: str, device: str = "auto") -> None:
        self.device = device
        try:
            import ray
        except ImportError as exc:
            raise RuntimeError(f"--ray-address {address!r} needs Ray, which is not installed: "
                               f"pip install 'companion-avoid[ray]' (or run without --ray-address)") from exc
        self._ray: Any = ray
        self._connected = not ray.is_initialized()      # ours to disconnect (a caller's ray.init stays theirs)
        if self._connected:
            ray.init(address=address)
        self._task: Any = ray.remote(fly_chunk)

    def evaluate(self, policy: Policy, genomes: torch.Tensor, worlds: Worlds, cfg: SimConfig, chunk: int,
                 compiled: bool) -> Rollout:
        refs = [self._task.remote(policy, genomes[i:i + chunk], worlds, cfg, compiled, self.device)
                for i in range(0, genomes.shape[0], chunk)]
        return _merge(list(self._ray.get(refs)))

    def close(self) -> None:
        """Disconnect from the cluster if this evaluator connected (the cluster itself keeps running)."""
        if self._connected and self._ray.is_initialized():
            self._ray.shutdown()
        self._connected = False


def _worker_init() -> None:
    torch.set_num_threads(1)


class PoolEvaluator:
    """Chunks in parallel worker processes on this machine, one torch thread each."""

    def __init__(self, workers: int, device: str = "cpu") -> None:
        import concurrent.futures

        self.device = device
        resolve_device(device)
        import multiprocessing

        self._pool = concurrent.futures.ProcessPoolExecutor(
            max_workers=workers, mp_context=multiprocessing.get_context("spawn"), initializer=_worker_init)

    def evaluate(self, policy: Policy, genomes: torch.Tensor, worlds: Worlds, cfg: SimConfig, chunk: int,
                 compiled: bool) -> Rollout:
        futures = [self._pool.submit(fly_chunk, policy, genomes[i:i + chunk], worlds, cfg, compiled, self.device)
                   for i in range(0, genomes.shape[0], chunk)]
        return _merge([f.result() for f in futures])

    def close(self) -> None:
        self._pool.shutdown()


def make_evaluator(ray_address: str, workers: int = 0, device: str = "auto") -> Evaluator:
    if ray_address:
        return RayEvaluator(ray_address, device)
    return PoolEvaluator(workers, device) if workers > 1 else LocalEvaluator(device)
