"""Learners: networks, losses and update steps (they know nothing of environments)."""
