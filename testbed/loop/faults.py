"""Link faults a scenario asks for (``[link]`` loss, corruption and ``faults`` windows), per robot.

:func:`link_settings_for` turns the scenario's ``[link]`` section into one
:class:`testbed.robots.link.LinkSettings` per robot; the fault windows count from the start of
the run (the links are told that moment with :meth:`testbed.robots.link.Link.set_fault_origin`).
"""

from __future__ import annotations

from testbed.loop.scenario import Scenario, link_latencies


def windows_for(scenario: Scenario, robot: int) -> tuple:
    """The ``(kind, start, end, value)`` windows of robot ``robot`` (1..N) on the run's clock."""
    return tuple((f["kind"], f["start"], f["end"], f.get("value", 0.0))
                 for f in scenario.link.faults if f["robot"] in (0, robot))


def link_settings_for(scenario: Scenario) -> list:
    """One LinkSettings per robot: latency, jitter, loss, corruption and the fault windows."""
    from testbed.robots.link import LinkSettings

    link = scenario.link
    return [LinkSettings(latency=latency, jitter=link.jitter, loss=link.loss, corruption=link.corruption,
                         faults=windows_for(scenario, i + 1))
            for i, latency in enumerate(link_latencies(link, scenario.n_robots))]


def describe_faults(scenario: Scenario) -> list[str]:
    """The injected faults in words (for the report)."""
    link = scenario.link
    out = []
    if link.loss:
        out.append(f"byte loss {100 * link.loss:g} % on every link")
    if link.corruption:
        out.append(f"byte corruption {100 * link.corruption:g} % on every link")
    for f in link.faults:
        who = "every robot" if f["robot"] == 0 else f"robot {f['robot']}"
        value = ""
        if f["kind"] in ("loss", "corruption"):
            value = f" {100 * f['value']:g} %"
        elif f["kind"] in ("latency", "jitter"):
            value = f" +{1000 * f['value']:g} ms"
        out.append(f"{f['kind']}{value} on {who} {f['start']:g}-{f['end']:g} s")
    return out
