"""Built-in inference modes: segment, pixel."""
