"""A compact seeded CMA-ES (numpy only), the optimiser's search over key values."""
from __future__ import annotations

import math

import numpy as np


class CMAES:
    """A compact (mu/mu_w, lambda) CMA-ES (Hansen's tutorial defaults), numpy only, seeded.

    ``ask()`` -> (lambda, n) candidates; ``tell(x, f)`` with the fitness to minimise.  The first
    generation contains the mean itself (the warm start is always evaluated).
    """

    def __init__(self, mean: np.ndarray, sigma: float, popsize: int, rng: np.random.Generator):
        n = mean.size
        self.n, self.lam, self.rng = n, int(popsize), rng
        self.mean = np.asarray(mean, dtype=float).copy()
        self.sigma = float(sigma)
        mu = self.lam // 2
        w = np.log(mu + 0.5) - np.log(np.arange(1, mu + 1))
        self.w = w / w.sum()
        self.mu = mu
        self.mueff = 1.0 / np.sum(self.w ** 2)
        me = self.mueff
        self.cc = (4 + me / n) / (n + 4 + 2 * me / n)
        self.cs = (me + 2) / (n + me + 5)
        self.c1 = 2 / ((n + 1.3) ** 2 + me)
        self.cmu = min(1 - self.c1, 2 * (me - 2 + 1 / me) / ((n + 2) ** 2 + me))
        self.damps = 1 + 2 * max(0.0, math.sqrt((me - 1) / (n + 1)) - 1) + self.cs
        self.chi_n = math.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n * n))
        self.pc = np.zeros(n)
        self.ps = np.zeros(n)
        self.C = np.eye(n)
        self.B = np.eye(n)
        self.D = np.ones(n)
        self.gen = 0

    def ask(self) -> np.ndarray:
        z = self.rng.standard_normal((self.lam, self.n))
        x = self.mean + self.sigma * (z * self.D) @ self.B.T
        if self.gen == 0:
            x[0] = self.mean
        return x

    def tell(self, x: np.ndarray, f: np.ndarray) -> None:
        order = np.argsort(f, kind="stable")
        sel = x[order[:self.mu]]
        old = self.mean
        self.mean = self.w @ sel
        y = (self.mean - old) / self.sigma
        c_inv_sqrt = self.B @ np.diag(1.0 / self.D) @ self.B.T
        self.ps = (1 - self.cs) * self.ps + math.sqrt(self.cs * (2 - self.cs) * self.mueff) * (c_inv_sqrt @ y)
        norm_ps = np.linalg.norm(self.ps)
        hsig = norm_ps / math.sqrt(1 - (1 - self.cs) ** (2 * (self.gen + 1))) / self.chi_n < 1.4 + 2 / (self.n + 1)
        self.pc = (1 - self.cc) * self.pc + hsig * math.sqrt(self.cc * (2 - self.cc) * self.mueff) * y
        art = (sel - old) / self.sigma
        self.C = ((1 - self.c1 - self.cmu) * self.C
                  + self.c1 * (np.outer(self.pc, self.pc) + (1 - hsig) * self.cc * (2 - self.cc) * self.C)
                  + self.cmu * (art.T * self.w) @ art)
        self.sigma *= math.exp((self.cs / self.damps) * (norm_ps / self.chi_n - 1))
        self.sigma = min(self.sigma, 2.0)
        self.C = 0.5 * (self.C + self.C.T)
        d2, self.B = np.linalg.eigh(self.C)
        self.D = np.sqrt(np.maximum(d2, 1e-20))
        self.gen += 1
