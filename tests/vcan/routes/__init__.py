"""Routes to a real kernel vcan0 on a host whose kernel has no CAN: a QEMU guest, or User-Mode Linux.

Each route boots a Linux kernel on the host's own filesystem (the same venv and checkout), brings up
vcan0 and runs one job script (`common.job_script`) inside; the job's exit status comes back through a
file on the host filesystem. shared/specs/vcan-in-qemu.md and vcan-in-uml.md hold the facts they rest on.
"""
