"""Kinova Gen3 over the Kortex API: backend interface, the real backend and a faithful fake."""
