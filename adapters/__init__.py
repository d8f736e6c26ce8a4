"""Robot I/O: FANUC Stream Motion (``fanuc``) and Kinova Kortex (``kortex``), each with a stand-in."""
