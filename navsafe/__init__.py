"""navsafe: safety-critical benchmark toolkit for end-to-end driving planners."""

__version__ = "0.1.0"
