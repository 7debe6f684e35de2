"""Testbed for fixed-time formation control of E-puck robots with non-identical input delays.

Implements Wang, Tnunay, Zuo, Lennox, Ding, "Fixed-Time Formation Control of Multi-Robot
Systems: Design and Experiments", with a synthetic overhead camera, a circle-marker localiser,
the paper's predictor and protocols, and the E-puck serial protocol end to end.
"""

__version__ = "0.1.0"

from testbed.kernel_cache import use_source_keyed_cache as _use_source_keyed_cache

_use_source_keyed_cache()

from testbed.lean_imports import install as _skip_scipy_linalg_at_start_up

_skip_scipy_linalg_at_start_up()
