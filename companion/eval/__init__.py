"""Evaluation: scenarios, worlds, the fast closed-loop harness, metrics and plots."""
