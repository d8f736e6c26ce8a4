"""The fixed-rate real-time loop (the Speedgoat's role), its clock, statistics and shared-memory bridge."""
