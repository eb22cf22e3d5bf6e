"""Fixtures for the base tests: the shared vcan0 fixtures (tests/vcan/fixtures.py)."""

from tests.vcan.fixtures import vcan_channel, vcan_link

__all__ = ["vcan_channel", "vcan_link"]
