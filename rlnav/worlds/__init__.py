"""World families as data: ``rlnav worlds`` draws a world from a family name and a seed and writes it
as an ordinary scenario file (docs/worlds.md)."""
