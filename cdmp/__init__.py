"""compliant-dmp common core: errors, the bus protocol, bus helpers, fixed-rate loops, the CLI."""

__version__ = "0.1.0"
