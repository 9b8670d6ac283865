"""Curation of the navsafe split.

Will hold (later issues): ranking navtest clips by a planner's PDMS, the SQLite label queue with
cross-checks, the NHTSA pre-crash typology, CLIP embedding and clustering (showing the split lies
in the periphery of the data) and split export.
"""
