"""A small catalogue of models, each a factory returning a :class:`mpfc.Model`."""

from mpfc.models.bicycle import bicycle
from mpfc.models.double_integrator import double_integrator
from mpfc.models.two_link_arm import two_link_arm
from mpfc.models.unicycle import unicycle
from mpfc.models.xy_table import xy_table

__all__ = ["unicycle", "bicycle", "xy_table", "two_link_arm", "double_integrator"]
