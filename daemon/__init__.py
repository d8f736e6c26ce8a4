"""The controller daemon: one robot, Zenoh RPC and telemetry, supervision, systemd notify."""
