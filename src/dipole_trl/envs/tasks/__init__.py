"""The six tasks, one file per task or task family."""
