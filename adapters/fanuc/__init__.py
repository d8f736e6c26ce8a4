"""FANUC Stream Motion (J519): codec, real-time client and a controller emulator."""
