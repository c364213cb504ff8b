"""The thesis's GA operators: selection, crossover sites, children per pair, mutation, elitism."""

from __future__ import annotations

import math

import pytest
import torch

from companion.learning.ga import GaConfig, crossover_sites, next_generation

L = 2663


def _population(p: int = 2000, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return torch.randn((p, L), generator=g, dtype=torch.float64), torch.randn(p, generator=g, dtype=torch.float64)


def test_crossover_sites_follow_n_half_eighth() -> None:
    sites = crossover_sites(200_000, L, torch.Generator().manual_seed(1)).double()
    assert float(sites.mean()) == pytest.approx(L / 2, rel=0.005)
    assert float(sites.std()) == pytest.approx(L / 8, rel=0.01)
    assert int(sites.min()) >= 1 and int(sites.max()) <= L - 1
    # the shape too, not only two moments: the empirical CDF against the normal's at -2..2 sigma
    # (Kolmogorov-Smirnov at 200k draws: a deviation above 0.005 has p < 1e-4 for a true normal; a
    # uniform with the same mean and sd is off by about 0.04 at one sigma)
    for z in (-2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 2.0):
        want = 0.5 * (1.0 + math.erf(z / math.sqrt(2.0)))
        got = float((sites <= L / 2 + z * L / 8).double().mean())
        assert abs(got - want) < 0.005, (z, got, want)


def test_each_generation_is_2000_children_of_the_best_400() -> None:
    genomes, fitness = _population()
    cfg = GaConfig(mutation_prob=0.0).validate()
    off = next_generation(genomes, fitness, cfg, torch.Generator().manual_seed(2))
    assert off.genomes.shape == (2000, L)
    best = set(torch.argsort(fitness, descending=True)[:400].tolist())
    rows = {tuple(r.tolist()[:3]): i for i, r in enumerate(genomes)}
    pair_children: dict[tuple[int, int], int] = {}
    for child, site in zip(off.genomes, off.sites.tolist(), strict=True):
        head = rows[tuple(child[:3].tolist())]          # the parent that leads up to the site
        tail = rows.get(tuple(child[-3:].tolist()))
        tail = next(i for i in best if torch.equal(genomes[i, site:], child[site:])) if tail is None else tail
        assert head in best and torch.equal(genomes[head, :site], child[:site])
        assert tail in best and torch.equal(genomes[tail, site:], child[site:])
        key = (min(head, tail), max(head, tail))
        pair_children[key] = pair_children.get(key, 0) + 1
    assert len(pair_children) == 200 and set(pair_children.values()) == {10}
    used = {i for k in pair_children for i in k}
    assert used == best                                   # every parent in exactly one pair


def test_mutation_rate_and_sigma_as_configured() -> None:
    genomes, fitness = _population(400)
    cfg = GaConfig(population=400, parents=80, children_per_pair=10, mutation_prob=0.05, mutation_sigma=0.25)
    off = next_generation(genomes, fitness, cfg.validate(), torch.Generator().manual_seed(3))
    plain = next_generation(genomes, fitness, GaConfig(population=400, parents=80, children_per_pair=10,
                                                       mutation_prob=0.0).validate(), torch.Generator().manual_seed(3))
    delta = off.genomes - plain.genomes                  # same draws for selection and sites: only mutation differs
    rate = float(off.mutated.double().mean())
    assert rate == pytest.approx(0.05, rel=0.03)
    assert torch.equal(delta != 0, off.mutated)
    assert float(delta[off.mutated].std()) == pytest.approx(0.25, rel=0.03)


def test_elitism_off_by_default_and_optional() -> None:
    genomes, fitness = _population(400)
    base = dict(population=400, parents=80, children_per_pair=10)
    off = next_generation(genomes, fitness, GaConfig(**base).validate(), torch.Generator().manual_seed(4))
    assert not any(bool((off.genomes == genomes[i]).all(dim=1).any()) for i in range(400))
    elite = next_generation(genomes, fitness, GaConfig(**base, elite=5).validate(), torch.Generator().manual_seed(4))
    top = torch.argsort(fitness, descending=True)[:5]
    assert torch.equal(elite.genomes[:5], genomes[top])


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ValueError, match=r"ga\.parents"):
        GaConfig(parents=401).validate()
    with pytest.raises(ValueError, match="population"):
        GaConfig(population=1000).validate()
    with pytest.raises(ValueError, match=r"ga\.mutation_prob"):
        GaConfig(mutation_prob=1.5).validate()
