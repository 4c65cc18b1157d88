"""Hypothesis fuzzing of every decoder and loader that reads outside input (make fuzz runs them long)."""
