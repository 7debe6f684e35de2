"""Exception types shared by every part of the testbed.

Every error a user can cause derives from :class:`TestbedError`; its message names the problem
and says what to change. The command line prints such errors without a traceback.
"""


class TestbedError(Exception):
    """An error caused by input or setup that the user can fix; the message says how."""

    __test__ = False  # not a pytest test class despite the name


class ConfigurationError(TestbedError, ValueError):
    """A parameter, scenario entry or file that is not allowed (names the key and what is allowed)."""
