"""A-PILCO (Chapter 7): chi-squared variance tracker, one-step residuals, model validation."""
