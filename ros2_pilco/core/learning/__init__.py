"""The learning loop: PILCO sessions (Algorithm 3.1) and A-PILCO relearning."""
