"""Built-in traversability scores: traction."""
