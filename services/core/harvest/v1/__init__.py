"""Generated from schemas/harvest/v1/*.proto by `make proto` (checked by tests/core/test_proto_current.py)."""
