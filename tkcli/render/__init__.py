"""Human tables and JSON documents. Only this package and cli import rich."""
