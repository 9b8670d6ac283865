"""Centaur: a scoring planner with cluster-entropy uncertainty and test-time training.

Will hold (later issues): the Hydra-style scoring planner over the 8192-trajectory vocabulary,
Hydra-SE, cluster entropy, test-time training (TTT) with its rollback, and the fallback layer.
Depends on ``navsafe`` (PDMS targets, agents protocol); ``navsafe`` never imports it.
"""
