"""From a problem to code: the transcription into an NLP and the code generation behind it.

- :mod:`~mpfc.ocp.transcription`: multiple shooting with RK4 (the discretization strategy),
- :mod:`~mpfc.ocp.codegen`: generated and compiled CasADi functions and their cache.
"""

from mpfc.ocp.transcription import MultipleShooting, Transcription

__all__ = ["MultipleShooting", "Transcription"]
