"""The genetic algorithm of the thesis ("GA Composition"), small and in torch.

Population P (2000), the best K (400) are parents, shuffled into K/2 pairs; each pair makes C (10)
children by single-point crossover at a site drawn from N(L/2, L/8) (L the genome length), a new site
per child, the leading parent alternating; the children replace the whole generation (elitism off,
as the thesis; `elite` > 0 keeps that many best unchanged, as an option). Every gene of every child
is then mutated with probability p by adding N(0, sigma = 0.25).
EvoTorch could host these operators, but they are a few tensor lines each; keeping them here keeps
the dependency list short and the statistics testable.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from companion.core.fields import Checked, Rule, also, bounded

Tensor = torch.Tensor


@dataclass(frozen=True, slots=True)
class GaConfig(Checked):
    WHERE = "ga"
    RULES = (
        Rule("population", lambda c: c.parents // 2 * c.children_per_pair == c.population,
             "must equal parents / 2 * children_per_pair = {parents} / 2 * {children_per_pair}"),
        Rule("elite", lambda c: c.elite <= c.parents, "must be at most parents={parents}"),
    )

    population: int = bounded(2000, 1, 10**9)
    parents: int = also(bounded(400, 1, 10**9), lambda p: p % 2 == 0, "must be even (they pair up)")
    children_per_pair: int = bounded(10, 1, 10**9)
    mutation_prob: float = bounded(0.02, 0, 1)
    mutation_sigma: float = bounded(0.25, 0, 1e6)
    elite: int = bounded(0, 0, 10**9)


@dataclass(frozen=True, slots=True)
class Offspring:
    genomes: Tensor      # (P, L)
    sites: Tensor        # (P,) crossover site of each child (genes [0, site) from the leading parent)
    mutated: Tensor      # (P, L) bool: which genes were mutated


def crossover_sites(n: int, length: int, gen: torch.Generator) -> Tensor:
    """n sites from N(L/2, L/8), rounded and kept inside [1, L - 1] so both parents contribute."""
    raw = torch.randn(n, generator=gen, dtype=torch.float64) * (length / 8.0) + length / 2.0
    return raw.round().clamp(1, max(length - 1, 1)).long()


def next_generation(genomes: Tensor, fitness: Tensor, cfg: GaConfig, gen: torch.Generator) -> Offspring:
    """The next population from this one (genomes (P, L), fitness (P,), higher is better)."""
    length = genomes.shape[1]
    order = torch.argsort(fitness, descending=True, stable=True)
    parents = genomes[order[:cfg.parents]]
    shuffled = parents[torch.randperm(cfg.parents, generator=gen)]
    a, b = shuffled[0::2], shuffled[1::2]                               # (K/2, L) pairs
    c = cfg.children_per_pair
    lead = torch.arange(c) % 2 == 0                                     # alternate the leading parent
    first = torch.where(lead[None, :, None], a[:, None, :], b[:, None, :]).reshape(-1, length)
    second = torch.where(lead[None, :, None], b[:, None, :], a[:, None, :]).reshape(-1, length)
    sites = crossover_sites(first.shape[0], length, gen)
    take_first = torch.arange(length)[None, :] < sites[:, None]
    children = torch.where(take_first, first, second)
    mutated = torch.rand(children.shape, generator=gen, dtype=torch.float64) < cfg.mutation_prob
    noise = torch.randn(children.shape, generator=gen, dtype=torch.float64).to(children.dtype) * cfg.mutation_sigma
    children = children + torch.where(mutated, noise, torch.zeros_like(noise))
    if cfg.elite:
        children[:cfg.elite] = genomes[order[:cfg.elite]]
        mutated[:cfg.elite] = False
    return Offspring(children, sites, mutated)
