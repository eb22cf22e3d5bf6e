"""A stand-in for the UFACTORY xArm 6 controller that the unmodified vendor SDK can drive over TCP.

Run it as its own process: `python -m firmware_shims.xarm --ip 127.0.0.1` (console script
`owmm-xarm-mock`). See `server.py` for ports, privileges and the fault-injection control socket.
"""
