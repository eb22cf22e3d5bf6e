"""The primitive layer: grasp G(g), Unlock/Rotate/Open on the 9-D control vector, release.

The same code drives the real robot and the simulation: it only uses the `Arm`, `MobileBase` and
`Clock` interfaces. See `agent.primitives.control` for the frames of every control component.
"""

from agent.primitives.config import PrimitiveConfig
from agent.primitives.control import ControlVector, control_vector
from agent.primitives.executor import PrimitiveExecutor

__all__ = ["ControlVector", "PrimitiveConfig", "PrimitiveExecutor", "control_vector"]
