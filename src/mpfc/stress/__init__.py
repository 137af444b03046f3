"""``mpfc stress``: the closed-loop reliability matrix (random starts, perturbed plants, faults, NaN, files, budgets)."""

from __future__ import annotations

__all__: list[str] = []
