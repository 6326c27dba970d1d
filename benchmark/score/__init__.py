"""Scoring: the estimates table, the metrics per solver and LED count, and the Cramér–Rao bound."""
