"""The controller's mode machine and per-tick law: :mod:`pprobot_model.controller_core`.

The core lives in the ROS-free model, where the offline experiment drives it too; this module
re-exports it for the node and its tests.
"""
from pprobot_model.controller_core import *  # noqa: F401,F403
from pprobot_model.controller_core import __all__  # noqa: F401
