"""Robotarium scripts on the testbed's E-pucks: ``testbed robotarium SCRIPT.py``, or
``from testbed.robotarium import Robotarium`` in a script (see ``docs/robotarium.md``)."""

from testbed.robotarium.api import Robotarium

__all__ = ["Robotarium"]
