"""Closed loop: event loop on a virtual or wall clock, scenarios, logging, reports and figures."""
