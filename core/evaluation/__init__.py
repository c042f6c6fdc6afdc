"""Objective evaluation: metrics (numpy), the FGD feature autoencoder, and the report."""
