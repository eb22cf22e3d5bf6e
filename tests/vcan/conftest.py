"""Makes the shared vcan fixtures available here even before tests/conftest.py registers them suite-wide."""

from tests.vcan.fixtures import vcan_channel, vcan_link

__all__ = ["vcan_channel", "vcan_link"]
