"""iamx: invalid action masking on a native, batched μRTS mining environment."""

__version__ = "0.1.0"
