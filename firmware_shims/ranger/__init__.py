"""A protocol-faithful AgileX Ranger Mini 2 base emulator on any python-can bus (vcan0 in tests)."""
