"""What a person reads from a problem or a run: Theorem 1's check, figures and animations.

- :mod:`~mpfc.analysis.stability`: the assumptions and conditions of Theorem 1, checked,
  and a terminal ingredient designed to meet them,
- :mod:`~mpfc.analysis.plot`, :mod:`~mpfc.analysis.plot_corridor`: figures of runs,
- :mod:`~mpfc.analysis.animate`: animations of runs.

The figure modules import Matplotlib; import them by name.
"""

__all__: list[str] = []
