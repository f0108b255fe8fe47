"""vmj: robust visual-motor Jacobian estimation for uncalibrated visual servoing."""

__version__ = "0.1.0"
SCHEMA_VERSION = 1

__all__ = ["SCHEMA_VERSION", "__version__"]
