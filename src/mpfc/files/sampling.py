"""Draws of a study's distributions: random, Latin hypercube or Sobol points, mapped through each quantile function.

A study's cases are a pure function of its file: the draws come from
``SeedSequence(seed)``, whose spawned children are also the runs' noise streams, so the
same file gives the same cases in every process. SciPy is imported only when a
distribution is drawn.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["Distribution", "DISTRIBUTIONS", "SAMPLINGS", "draw"]

#: Each distribution's kind -> the names of its two parameters in a study file.
DISTRIBUTIONS = {"uniform": ("low", "high"), "normal": ("mean", "std"), "lognormal": ("mu", "sigma")}
#: How the quantiles are drawn: independent uniforms, a Latin hypercube, or a scrambled Sobol sequence.
SAMPLINGS = ("random", "lhs", "sobol")


@dataclass(frozen=True)
class Distribution:
    """A random value: ``kind`` is ``"uniform"`` (a, b = low, high), ``"normal"`` (mean, std) or ``"lognormal"`` (mu, sigma)."""

    kind: str
    a: float
    b: float

    def ppf(self, q: np.ndarray) -> np.ndarray:
        """The values at the quantiles ``q`` in (0, 1)."""
        from scipy import stats

        if self.kind == "uniform":
            return self.a + (self.b - self.a) * q
        z = stats.norm.ppf(q)
        return self.a + self.b * z if self.kind == "normal" else np.exp(self.a + self.b * z)


def draw(distributions: Sequence[Distribution], samples: int, *, seed: int, sampling: str) -> np.ndarray:
    """``samples`` draws of each distribution, shape ``(samples, len(distributions))``.

    Parameters
    ----------
    distributions
        The distributions, one column each.
    samples
        Rows.
    seed
        The study's seed: the quantiles come from ``default_rng(SeedSequence(seed))``.
    sampling
        ``"random"``, ``"lhs"`` or ``"sobol"`` (see :data:`SAMPLINGS`).
    """
    d = len(distributions)
    if d == 0:
        return np.zeros((samples, 0))
    rng = np.random.default_rng(np.random.SeedSequence(seed))  # the runs' streams are its spawned children
    if sampling == "random":
        q = rng.random((samples, d))
    else:
        from scipy.stats import qmc

        engine = qmc.LatinHypercube(d, seed=rng) if sampling == "lhs" else qmc.Sobol(d, scramble=True, seed=rng)
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*balance properties of Sobol.*")
            q = engine.random(samples)
    q = np.clip(q, 1e-12, 1 - 1e-12)  # Sobol's scrambled points may touch 0; ppf(0) = -inf
    return np.column_stack([dist.ppf(q[:, j]) for j, dist in enumerate(distributions)])
