"""The arm family: the `Arm` interface and its backends (xArm 6 over TCP via the vendor SDK)."""
