"""Articulated instrument models (MJCF) and their torch forward kinematics.

One folder per instrument holds `<name>.xml` (the instrument only), `scene.xml` (the
instrument under an endoscope camera and light) and a README on where its numbers come
from. `load_instrument("lnd")` reads the MJCF through MuJoCo once and keeps the
kinematic tree as plain arrays, so fitting never calls MuJoCo.
"""

from surgvil_label.instruments.model import (
    JOINT_NAMES,
    Geom,
    Instrument,
    Link,
    available_instruments,
    load_instrument,
)

__all__ = ["JOINT_NAMES", "Geom", "Instrument", "Link", "available_instruments", "load_instrument"]
