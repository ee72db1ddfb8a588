"""A global phase before the gradient tuner: CMA-ES over the tuner's unconstrained coordinates z.

    searches = islands(z0_row, seed, 3)                     # z0_row: list of the free gains' z
    best_row, record = explore(risk_rows, searches, generations=40)

Why: on the realistic preset the best gains found lie in a narrow valley on four bounds of the box
(gamma1 = gamma2 = 1, K* at its floor, gamma0 at the clip, K1 ~250x Table 1's), behind a ridge
that the gradient tuner's restarts around Table 1 do not cross (docs/tuning.md, "Where CMA-ES's
optimum lies"); CMA-ES, forward losses only, finds it. The gradient tuner then starts from there.

CMA-ES is the `cma` package's `CMAEvolutionStrategy(z0, sigma0)` drawing its normals from
`numpy.random.RandomState(seed + 1).randn` (the numbers its own {'seed': seed + 1} would give, from
a generator of the search's own: islands side by side must not share numpy's global one), default
population (4 + 3 ln d), ask/tell; when it stops before its generations are done it restarts from
its best point with twice the population (IPOP, up to 8x the default population). Its budget is a
number of generations, not seconds, so the result is the same on every machine and number of
devices (the losses are: `parallel.element_map`).

Islands (`--islands N`, default 3): N independent searches from the same start share the first half
of the generations (each (G // 2) // N, their candidates evaluated as one batch per generation); the
one of least risk then runs the rest alone. Why: one search decides its basin within ~10
generations, and from Table 1 3 of 10 seeds of a single search ended in a valley with the switching
term off (gamma2 or K2 at its floor, training risk 0.016-0.018 against 0.003-0.005; seed 2's tuned
gains then tracked 11x worse held out than seed 0's). Measured (docs/tuning.md, "Three islands by
default"): 3 islands with 60 generations stall for 1 of the same 10 seeds at sigma0 = 0.3, none at the
default 1.0 ("A wider first step"). With N = 1 the search is the single one, bit for bit.
"""
from __future__ import annotations

import math
import time

import numpy as np

CMA_SIGMA0 = 1.0  # initial step [z units]: exp(1) = 2.7x on a log-coordinate gain. 0.3 (until 2026-12-24) left an
# island in the switching-off valley about half the time (16 of 30 islands above 0.01 at the choice), all three for
# 1 of 10 seeds; with 1.0, 3 of 30 islands and no seed (docs/tuning.md, "A wider first step")
MAX_POPULATION_FACTOR = 8  # IPOP doubles the population at most to this multiple of the default (a flat
# loss, every candidate diverged, makes cma stop at once: unbounded doubling would never end)


class CMASearch:
    """ask() -> list of z rows; tell(rows, losses); `best` = (lowest loss told, its row)."""

    def __init__(self, z0, seed: int, sigma0: float = CMA_SIGMA0):
        try:
            import cma
        except ImportError:  # pragma: no cover - a dependency of the package
            raise ImportError("the CMA-ES phase needs the 'cma' package: pip install cma") from None
        self.cma, self.seed, self.sigma0, self.restarts = cma, int(seed), float(sigma0), 0
        self.es = cma.CMAEvolutionStrategy(list(map(float, z0)), self.sigma0, self._options())
        self.popsize = self.default_popsize = self.es.popsize
        self.best = (math.inf, list(map(float, z0)))

    def _options(self) -> dict:
        """cma's options: its normal draws from a generator of this search's own, the stream that cma's
        {'seed': seed + 1 + restarts} gives numpy's global one (so the same numbers), but never shared
        with another search alive at the same time (islands) nor moved by other users of numpy.random."""
        return {"seed": math.nan, "randn": np.random.RandomState(self.seed + 1 + self.restarts).randn, "verbose": -9}

    def ask(self) -> list:
        if self.es.stop():  # IPOP restart from the best point: the generations are not left unused
            self.restarts += 1
            self.popsize = min(2 * self.popsize, MAX_POPULATION_FACTOR * self.default_popsize)
            self.es = self.cma.CMAEvolutionStrategy(self.best[1], self.sigma0, {**self._options(),
                                                                                 "popsize": self.popsize})
        self._asked = self.es.ask()
        return [list(map(float, r)) for r in self._asked]

    def tell(self, rows, losses) -> None:
        losses = [float(v) if math.isfinite(v) else 1e300 for v in losses]  # cma needs finite values
        self.es.tell(self._asked, losses)
        for r, v in zip(rows, losses):
            if v < self.best[0]:
                self.best = (v, list(r))


def islands(z0, seed: int, n: int, sigma0: float = CMA_SIGMA0) -> list:
    """n CMASearch from z0: the first with `seed` (the single search's stream), the others with seeds
    drawn from numpy's SeedSequence([seed, i]) (independent of every other seed's islands)."""
    seeds = [int(seed)] + [int(np.random.SeedSequence([int(seed), i]).generate_state(1)[0] % (2 ** 31 - 2))
                           for i in range(1, int(n))]
    return [CMASearch(z0, s, sigma0) for s in seeds]


def explore(risk_rows, searches, generations: int, log=None):
    """Run `generations` generations of CMA-ES on risk_rows(Z) -> (n,) risks of the n z rows, after
    evaluating the start (so the result is never worse than the start). `searches`: one CMASearch, or
    a list of N from the same start (`islands`): each runs (generations // 2) // N generations, all
    evaluated together, and the one of least risk then runs the remaining generations.

    Returns (the row of the lowest risk seen, record dict: generations, evaluations (the start's
    included), best risk, start risk, seconds, restarts and population (of the island kept), islands,
    scout (generations per island before the choice), island_risks (each one's best then), island
    (the index kept), per-generation best risk)."""
    t0 = time.perf_counter()
    searches = [searches] if isinstance(searches, CMASearch) else list(searches)
    n, gens = len(searches), int(generations)
    scout = (gens // 2) // n if n > 1 else 0
    start = float(np.asarray(risk_rows([searches[0].best[1]]), np.float64)[0])
    for s in searches:
        s.best = (start if math.isfinite(start) else math.inf, s.best[1])
    trace = []
    evals = 1
    for g in range(scout):  # the islands side by side: one batch of every island's candidates
        rows = [s.ask() for s in searches]
        losses = np.asarray(risk_rows([r for rr in rows for r in rr]), np.float64)
        ends = np.cumsum([0] + [len(rr) for rr in rows])
        for s, rr, a, b in zip(searches, rows, ends[:-1], ends[1:]):
            s.tell(rr, losses[a:b])
        evals += len(losses)
        trace.append(min(s.best[0] for s in searches))
    island_risks = [s.best[0] for s in searches]
    k = int(np.argmin(island_risks))
    search = searches[k]
    if scout and log is not None:
        log(f"explore: {n} islands x {scout} generations, best training risks "
            + ", ".join(f"{v:.4g}" for v in island_risks) + f"; island {k} goes on")
    for g in range(n * scout, gens):
        rows = search.ask()
        losses = np.asarray(risk_rows(rows), np.float64)
        search.tell(rows, losses)
        evals += len(rows)
        trace.append(search.best[0])
        if log is not None and (g + 1) % 10 == 0:
            log(f"explore: generation {g + 1}/{gens}, best training risk {search.best[0]:.4g}")
    return list(search.best[1]), dict(generations=gens, evaluations=evals, best_risk=search.best[0],
                                      start_risk=start, seconds=time.perf_counter() - t0, restarts=search.restarts,
                                      population=search.popsize, islands=n, scout=scout, island_risks=island_risks,
                                      island=k, trace=trace)
