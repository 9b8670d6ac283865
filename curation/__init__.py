"""Curation of the navsafe split: rank clips, label frames, check each other, cluster, export.

The pipeline of the seed paper (Sec. 4, Fig. 3) for curators who never touch Python:
`navsafe curate rank` sorts clips by planners' PDMS (and a planner-agnostic vocabulary difficulty),
`navsafe curate queue` fills an SQLite label queue, `navsafe label` is the keyboard-driven labelling
screen (and `--verify` the second curator's), `navsafe curate embed` / `cluster` show with CLIP that
the split lies in the periphery of the data, `navsafe curate cycle` queues the next round and
`navsafe curate export` writes the split (NAVSIM scene filter, categories, datasheet).
"""
