"""Gaussian-process dynamics model: kernel and posterior, evidence maximisation, sparse (FITC)
posterior, moments of a GP at a Gaussian input.
"""
