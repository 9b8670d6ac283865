"""Pictures: bird's-eye views and camera panels (matplotlib, Agg)."""
