"""Tracking and safety algorithms, pure and I/O-free: JPC (ruckig; lab min-norm), PD, JSSA, SSA.

Entry points: ``pipeline.FanucTick`` / ``pipeline.KinovaTick`` (one control tick each),
``jpc.RuckigJPC`` / ``jpc.MinNormJPC``, ``pd.PDTracker``, ``jssa.JSSA``, ``ssa.SSA``,
``human_motion.HumanMotionEstimator``, ``sim.simulate`` / ``sim.run_sweep``.
Equations, parameters and measured figures: docs/control.md.
"""
