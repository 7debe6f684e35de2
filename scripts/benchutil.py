"""Helpers shared by the benchmark scripts."""

from __future__ import annotations


def load_average() -> str:
    """The 1, 5 and 15 minute load averages of the machine, as /proc/loadavg gives them."""
    try:
        with open("/proc/loadavg", encoding="ascii") as handle:
            return " ".join(handle.read().split()[:3])
    except OSError:
        return "n/a"
