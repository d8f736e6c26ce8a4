"""Benchmarks. Each module ``bench/<name>.py`` defines ``run(argv) -> dict`` and prints JSON via ``handover bench <name>``."""
