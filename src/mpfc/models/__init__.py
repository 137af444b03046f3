"""A small catalogue of models, each a factory returning a :class:`mpfc.Model`."""

from .unicycle import unicycle

__all__ = ["unicycle"]
