"""handlab protocols package."""

from pathlib import Path

__all__ = ["LIBRARY_DIR"]

#: The folder of the library protocol files (``<protocol id>.toml``).
LIBRARY_DIR: Path = Path(__file__).resolve().parent / "library"
