"""The leaderboard: submissions, the results store and per-category reports.

Will hold (later issues): submissions as agents (code) or trajectory files, a results store, and
per-category reports (Markdown, CSV, LaTeX, HTML with plots) with mean +- std over seeds,
confidence intervals and the human upper bound.
"""
