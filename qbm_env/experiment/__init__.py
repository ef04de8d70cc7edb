"""Ensembles of realizations, named studies, their summaries and plots (``qbm experiment``)."""
