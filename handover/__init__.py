"""safe-handover: a real-time controller for safe, task-agnostic human-robot handover.

The package is split by concept (see README.md, "Architecture"):

- ``handover.proto``     wire contract: msgspec Structs, key expressions, codec
- ``handover.models``    robot and human models, kinematics (Pinocchio), capsule distance
- ``handover.control``   pure, I/O-free tracking and safety algorithms (JPC, PD, JSSA, SSA)
- ``handover.adapters``  robot I/O: FANUC Stream Motion, Kinova Kortex, and their stand-ins
- ``handover.rt_loop``   the fixed-rate real-time loop and its shared-memory bridge
- ``handover.daemon``    the controller daemon: Zenoh RPC, telemetry, supervision
- ``handover.task``      perception, lighting and user adaptation, the handover state machine
- ``handover.clients``   client library and the ``handover`` CLI
- ``handover.bench``     benchmarks printing JSON
"""

from handover.errors import HandoverError

__version__ = "0.1.0"
__all__ = ["HandoverError", "__version__"]
