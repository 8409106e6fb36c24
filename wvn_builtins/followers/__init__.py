"""Built-in followers."""
