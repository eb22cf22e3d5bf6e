"""The mobile base family: the `MobileBase` interface and its backends (CAN driver for the Ranger Mini 2)."""
