"""Python client of the microsteer API: steering, waits and recorded runs."""

from .client import ApiError, Client, Event, Lease, Obstacle, Run, Status

__all__ = ["ApiError", "Client", "Event", "Lease", "Obstacle", "Run", "Status"]
