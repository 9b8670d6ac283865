"""Evaluation runs: agents over a split, metric caches, PDMS per token, per-category tables."""
