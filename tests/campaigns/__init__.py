"""Long-running campaigns, run as modules (``python -m tests.campaigns.<name>``); pytest does
not collect them (no ``test_`` prefix). Test modules may import their shared pieces."""
