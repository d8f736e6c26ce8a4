"""Tracking and safety algorithms, pure and I/O-free: JPC (ruckig; lab min-norm), PD, JSSA, SSA."""
