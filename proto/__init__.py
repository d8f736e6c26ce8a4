"""The wire contract: msgspec Structs for every message and RPC, key expressions, codec."""
