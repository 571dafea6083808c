"""Unit tests of the controller package (the supervisor core, modes, teaching)."""
