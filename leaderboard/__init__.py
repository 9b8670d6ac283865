"""The leaderboard: submissions, the board store, per-category reports with confidence intervals.

Planner authors submit an agent (run here), a trajectories file (Parquet / JSON) or NAVSIM's
`submission.pkl` (read by a restricted unpickler: no code runs); every file is validated first
(one line per problem, naming token and field). `navsafe leaderboard report` writes the paper's
Table 4 layout (categories as columns, Num. Scenarios, micro and macro overall), mean +- std over
seeds, bootstrap intervals, subscore tables, plots, a failure gallery and one self-contained HTML
file; `compare` gives paired differences per category with intervals and permutation p-values.
"""
