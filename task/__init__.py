"""The task level: perception, g() lighting adaptation, f() user adaptation, the handover state machine."""
