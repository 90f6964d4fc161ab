"""freecap-graph."""
