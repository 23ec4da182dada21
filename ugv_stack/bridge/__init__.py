"""Bridges between ugv-stack messages and the outside: the simulator (``bridge.sim``, needs the
``sim`` extra and is never imported by the onboard path) and wire formats."""
