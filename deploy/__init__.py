"""Deployment data shipped with the package: robot profiles, Zenoh configs, systemd units."""
