"""Reliability and security tests (issue 9): bad input, separate hosts, credentials.

A package so that its ``conftest`` and support modules do not collide with the top-level
``tests/conftest.py`` (pytest imports both as ``conftest`` otherwise).
"""
