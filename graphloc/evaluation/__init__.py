"""Evaluation: trajectory errors, NEES consistency verdicts, sonar feature quality."""
