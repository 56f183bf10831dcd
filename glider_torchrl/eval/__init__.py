"""Evaluation: fly the actors decentralised through the flight stack, the paper's table, the figures."""
