"""A small catalogue of models, each a factory returning a :class:`mpfc.Model`."""

from .bicycle import bicycle
from .double_integrator import double_integrator
from .two_link_arm import two_link_arm
from .unicycle import unicycle
from .xy_table import xy_table

__all__ = ["unicycle", "bicycle", "xy_table", "two_link_arm", "double_integrator"]
