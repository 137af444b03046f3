"""A small catalogue of models, each a factory returning a :class:`mpfc.Model`, and robot arms from their
URDF (:func:`from_urdf`, :mod:`mpfc.models.urdf`)."""

from mpfc.models.bicycle import bicycle
from mpfc.models.double_integrator import double_integrator
from mpfc.models.two_link_arm import two_link_arm
from mpfc.models.unicycle import unicycle
from mpfc.models.urdf import from_urdf
from mpfc.models.xy_table import xy_table

#: The catalogue's factories (``[model] catalogue = NAME`` in problem files).
CATALOGUE = ("unicycle", "bicycle", "xy_table", "two_link_arm", "double_integrator")

__all__ = ["unicycle", "bicycle", "xy_table", "two_link_arm", "double_integrator", "from_urdf", "CATALOGUE"]
