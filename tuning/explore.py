"""A global phase before the gradient tuner: CMA-ES over the tuner's unconstrained coordinates z.

    search = CMASearch(z0_row, seed)                        # z0_row: list of the free gains' z
    best_row, record = explore(risk_rows, search, generations=60)

Why: on the realistic preset the best gains found lie in a narrow valley on four bounds of the box
(gamma1 = gamma2 = 1, K* at its floor, gamma0 at the clip, K1 ~250x Table 1's), behind a ridge
that the gradient tuner's restarts around Table 1 do not cross (docs/tuning.md, "Where CMA-ES's
optimum lies"); CMA-ES, forward losses only, finds it. The gradient tuner then starts from there.

CMA-ES is the `cma` package's `CMAEvolutionStrategy(z0, sigma0, {'seed': seed + 1})` (its seed 0
means "the clock", hence seed + 1), default population (4 + 3 ln d), ask/tell; when it stops
before its generations are done it restarts from its best point with twice the population
(IPOP, up to 8x the default population). Its budget is a number of generations, not seconds, so the result is the same on every
machine and number of devices (the losses are: `parallel.element_map`).
"""
from __future__ import annotations

import math
import time

import numpy as np

CMA_SIGMA0 = 0.3  # initial step [z units]: exp(0.3) = 1.35x on a log-coordinate gain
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
        self.es = cma.CMAEvolutionStrategy(list(map(float, z0)), self.sigma0, {"seed": self.seed + 1, "verbose": -9})
        self.popsize = self.default_popsize = self.es.popsize
        self.best = (math.inf, list(map(float, z0)))

    def ask(self) -> list:
        if self.es.stop():  # IPOP restart from the best point: the generations are not left unused
            self.restarts += 1
            self.popsize = min(2 * self.popsize, MAX_POPULATION_FACTOR * self.default_popsize)
            self.es = self.cma.CMAEvolutionStrategy(self.best[1], self.sigma0, {
                "seed": self.seed + 1 + self.restarts, "verbose": -9, "popsize": self.popsize})
        self._asked = self.es.ask()
        return [list(map(float, r)) for r in self._asked]

    def tell(self, rows, losses) -> None:
        losses = [float(v) if math.isfinite(v) else 1e300 for v in losses]  # cma needs finite values
        self.es.tell(self._asked, losses)
        for r, v in zip(rows, losses):
            if v < self.best[0]:
                self.best = (v, list(r))


def explore(risk_rows, search: CMASearch, generations: int, log=None):
    """Run `generations` generations of `search` on risk_rows(Z) -> (n,) risks of the n z rows, after
    evaluating its start (so the result is never worse than the start).

    Returns (the row of the lowest risk seen, record dict: generations, evaluations (the start's
    included), best risk, start risk, seconds, restarts, population, per-generation best risk)."""
    t0 = time.perf_counter()
    start = float(np.asarray(risk_rows([search.best[1]]), np.float64)[0])
    search.best = (start if math.isfinite(start) else math.inf, search.best[1])
    trace = []
    evals = 1
    for g in range(int(generations)):
        rows = search.ask()
        losses = np.asarray(risk_rows(rows), np.float64)
        search.tell(rows, losses)
        evals += len(rows)
        trace.append(search.best[0])
        if log is not None and (g + 1) % 10 == 0:
            log(f"explore: generation {g + 1}/{generations}, best training risk {search.best[0]:.4g}")
    return list(search.best[1]), dict(generations=int(generations), evaluations=evals, best_risk=search.best[0],
                                      start_risk=start,
                                      seconds=time.perf_counter() - t0, restarts=search.restarts,
                                      population=search.popsize, trace=trace)
