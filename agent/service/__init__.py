"""What the agent needs to run as a service: exit statuses, the stop on SIGTERM/SIGINT, the run lock
and the systemd notify protocol."""
