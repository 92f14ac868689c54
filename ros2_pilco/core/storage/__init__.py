"""Datasets of trials and their persistence (artefacts, journals, locks)."""
