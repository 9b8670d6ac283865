"""NAVSIM / nuplan module path (see navsafe.compat)."""
